#include "sim/builtin_tracks.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <fstream>
#include <map>
#include <sstream>

#include "base/angles.h"
#include "sim/builtin_track_data.h"

namespace driftlab {
namespace {

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

const std::map<std::string, std::string>& Aliases() {
  static const auto* aliases = new std::map<std::string, std::string>{
      {"lkarting", "senato"}, {"willow_springs", "willow_springs_big_willow"}};
  return *aliases;
}

// Generator parameters: defaults, documented ranges, and what the caller set.
class Params {
 public:
  Params(std::string track, std::map<std::string, std::string> given)
      : track_(std::move(track)), given_(std::move(given)) {}

  // Reads a numeric parameter within [lo, hi].
  double Get(const std::string& key, double def, double lo, double hi) {
    known_.push_back(key);
    auto it = given_.find(key);
    if (it == given_.end()) return def;
    char* end = nullptr;
    const double v = std::strtod(it->second.c_str(), &end);
    if (it->second.empty() || end != it->second.c_str() + it->second.size() || !std::isfinite(v) ||
        v < lo || v > hi) {
      std::ostringstream os;
      os << "track '" << track_ << "': parameter " << key << "=" << it->second
         << " is not a number in [" << lo << ", " << hi << "]";
      if (error_.ok()) error_ = Status::InvalidArgument(os.str());
    }
    return v;
  }
  std::string GetWord(const std::string& key, const std::string& def,
                      const std::vector<std::string>& allowed) {
    known_.push_back(key);
    auto it = given_.find(key);
    if (it == given_.end()) return def;
    if (std::find(allowed.begin(), allowed.end(), it->second) == allowed.end() && error_.ok()) {
      error_ = Status::InvalidArgument("track '" + track_ + "': parameter " + key + "=" +
                                       it->second + " is not one of the allowed values");
    }
    return it->second;
  }
  // OK when every given key was read and every value was valid.
  Status Finish() const {
    if (!error_.ok()) return error_;
    for (const auto& [k, v] : given_) {
      if (std::find(known_.begin(), known_.end(), k) == known_.end()) {
        std::string list;
        for (const auto& n : known_) list += (list.empty() ? "" : ", ") + n;
        return Status::InvalidArgument("track '" + track_ + "': unknown parameter '" + k +
                                       "' (known: " + list + ")");
      }
    }
    return Status::Ok();
  }

 private:
  std::string track_;
  std::map<std::string, std::string> given_;
  std::vector<std::string> known_;
  Status error_;
};

// Builds centreline points from straight and arc pieces, sampled every 0.5 m.
class CurveBuilder {
 public:
  explicit CurveBuilder(double half_width_m) : w_(half_width_m) { Emit(); }
  void Straight(double length_m) {
    const int n = std::max(1, static_cast<int>(std::ceil(length_m / kSample)));
    for (int i = 0; i < n; ++i) {
      x_ += std::cos(heading_) * length_m / n;
      y_ += std::sin(heading_) * length_m / n;
      Emit();
    }
  }
  // Arc of `radius_m` turning by `angle_rad` (positive: left).
  void Arc(double radius_m, double angle_rad) {
    const double len = radius_m * std::abs(angle_rad);
    const int n = std::max(2, static_cast<int>(std::ceil(len / kSample)));
    const double sign = angle_rad > 0 ? 1.0 : -1.0;
    const double cx = x_ - sign * radius_m * std::sin(heading_);
    const double cy = y_ + sign * radius_m * std::cos(heading_);
    const double h0 = heading_;
    for (int i = 1; i <= n; ++i) {
      const double h = h0 + angle_rad * i / n;
      x_ = cx + sign * radius_m * std::sin(h);
      y_ = cy - sign * radius_m * std::cos(h);
      heading_ = h;
      Emit();
    }
  }
  const std::vector<TrackPoint>& points() const { return pts_; }

 private:
  static constexpr double kSample = 0.5;
  void Emit() { pts_.push_back({x_, y_, w_, w_, 0}); }
  double w_, x_ = 0, y_ = 0, heading_ = 0;
  std::vector<TrackPoint> pts_;
};

struct Hairpin {
  double radius_m, angle_deg;
};
constexpr Hairpin kGradedHairpins[5] = {{40, 60}, {30, 90}, {22, 120}, {16, 150}, {12, 180}};

StatusOr<Track> Generate(const std::string& base, const std::string& spec,
                         const std::map<std::string, std::string>& given,
                         const TrackOptions& options) {
  Params p(spec, given);
  const std::string source = "builtin:" + spec;
  if (base == "straight") {
    const double length = p.Get("length", 200, 20, 5000);
    const double width = p.Get("width", 5, 1, 50);
    if (Status s = p.Finish(); !s.ok()) return s;
    CurveBuilder b(width);
    b.Straight(length);
    return Track::FromPoints(b.points(), false, source, spec, options);
  }
  auto hairpin = [&](double def_radius, double def_angle) -> StatusOr<Track> {
    const double radius = p.Get("radius", def_radius, 3, 500);
    const double angle = p.Get("angle", def_angle, 10, 180);
    const double width = p.Get("width", 5, 1, 50);
    const double approach = p.Get("approach", 60, 5, 2000);
    const double exit = p.Get("exit", 60, 5, 2000);
    const std::string dir = p.GetWord("dir", "left", {"left", "right"});
    if (Status s = p.Finish(); !s.ok()) return s;
    CurveBuilder b(width);
    b.Straight(approach);
    b.Arc(radius, (dir == "left" ? 1 : -1) * DegToRad(angle));
    b.Straight(exit);
    return Track::FromPoints(b.points(), false, source, spec, options);
  };
  if (base == "hairpin") return hairpin(20, 180);
  if (base.rfind("hairpin-", 0) == 0 && base.size() == 9 && base[8] >= '1' && base[8] <= '5') {
    const Hairpin& h = kGradedHairpins[base[8] - '1'];
    return hairpin(h.radius_m, h.angle_deg);
  }
  if (base == "hairpin-chain") {
    const double count_value = p.Get("count", 4, 1, 20);
    const int count = std::isfinite(count_value) && count_value >= 1 && count_value <= 20
                          ? static_cast<int>(count_value)
                          : 1;  // Finish() reports the bad value.
    const double radius = p.Get("radius", 16, 3, 500);
    const double angle = p.Get("angle", 180, 10, 180);
    const double width = p.Get("width", 5, 1, 50);
    const double gap = p.Get("gap", 40, 5, 2000);
    if (Status s = p.Finish(); !s.ok()) return s;
    CurveBuilder b(width);
    b.Straight(gap);
    for (int i = 0; i < count; ++i) {
      b.Arc(radius, (i % 2 == 0 ? 1 : -1) * DegToRad(angle));
      b.Straight(gap);
    }
    return Track::FromPoints(b.points(), false, source, spec, options);
  }
  return Status::NotFound("");
}

}  // namespace

std::vector<BuiltinTrackInfo> ListBuiltinTracks() {
  std::vector<BuiltinTrackInfo> out;
  for (int i = 0; i < internal::kNumEmbeddedTrackFiles; ++i) {
    out.push_back(
        {internal::kEmbeddedTrackFiles[i].name, "file", internal::kEmbeddedTrackFiles[i].path});
  }
  std::sort(out.begin(), out.end(),
            [](const BuiltinTrackInfo& a, const BuiltinTrackInfo& b) { return a.name < b.name; });
  out.push_back({"straight", "generated", "length=200 width=5"});
  out.push_back(
      {"hairpin", "generated", "radius=20 angle=180 width=5 approach=60 exit=60 dir=left"});
  for (int i = 0; i < 5; ++i) {
    std::ostringstream os;
    os << "graded hairpin " << i + 1 << "/5: radius=" << kGradedHairpins[i].radius_m
       << " angle=" << kGradedHairpins[i].angle_deg;
    out.push_back({"hairpin-" + std::to_string(i + 1), "generated", os.str()});
  }
  out.push_back({"hairpin-chain", "generated", "count=4 radius=16 angle=180 width=5 gap=40"});
  return out;
}

StatusOr<std::string> BuiltinTrackCsv(const std::string& name) {
  std::string key = Lower(name);
  if (auto it = Aliases().find(key); it != Aliases().end()) key = it->second;
  for (int i = 0; i < internal::kNumEmbeddedTrackFiles; ++i) {
    if (key == internal::kEmbeddedTrackFiles[i].name)
      return std::string(internal::kEmbeddedTrackFiles[i].csv);
  }
  return Status::NotFound("no shipped track file named '" + name + "'");
}

StatusOr<Track> LoadBuiltinTrack(const std::string& spec_in, const TrackOptions& options) {
  const std::string spec = Lower(spec_in);
  std::string base = spec;
  std::map<std::string, std::string> given;
  if (const auto colon = spec.find(':'); colon != std::string::npos) {
    base = spec.substr(0, colon);
    std::istringstream is(spec.substr(colon + 1));
    std::string kv;
    while (std::getline(is, kv, ',')) {
      const auto eq = kv.find('=');
      if (eq == std::string::npos || eq == 0) {
        return Status::InvalidArgument("track '" + spec_in + "': parameter '" + kv +
                                       "' is not of the form key=value");
      }
      given[kv.substr(0, eq)] = kv.substr(eq + 1);
    }
  }
  if (auto it = Aliases().find(base); it != Aliases().end()) base = it->second;
  for (int i = 0; i < internal::kNumEmbeddedTrackFiles; ++i) {
    const auto& f = internal::kEmbeddedTrackFiles[i];
    if (base == f.name) {
      if (!given.empty()) {
        return Status::InvalidArgument("track '" + spec_in +
                                       "': a shipped track takes no parameters");
      }
      return Track::FromCsvText(f.csv, std::string("builtin:") + f.path, f.name, options);
    }
  }
  StatusOr<Track> generated = Generate(base, spec, given, options);
  if (generated.ok() || generated.status().code() != StatusCode::kNotFound) return generated;
  std::string names;
  for (const auto& t : ListBuiltinTracks()) names += (names.empty() ? "" : ", ") + t.name;
  return Status::NotFound("unknown track '" + spec_in + "': not a file and not a built-in name (" +
                          names + ")");
}

StatusOr<Track> LoadTrack(const std::string& file_or_name, const TrackOptions& options) {
  if (std::ifstream(file_or_name).good()) return Track::LoadCsvFile(file_or_name, options);
  return LoadBuiltinTrack(file_or_name, options);
}

}  // namespace driftlab
