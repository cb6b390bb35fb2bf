#include <iomanip>
#include <ostream>
#include <sstream>

#include "base/json.h"
#include "server/commands.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

constexpr const char* kTrackUsage =
    "usage: driftlabd track info <file|name> [--json] [--step M]\n"
    "       driftlabd track list [--json]\n";

int Usage(std::ostream& err, const std::string& problem) {
  err << "driftlabd track: " << problem << "\n" << kTrackUsage;
  return 2;
}

}  // namespace

int RunTrackCommand(const std::vector<std::string>& args, std::ostream& out, std::ostream& err) {
  if (args.empty()) return Usage(err, "missing subcommand");
  bool json = false;
  std::vector<std::string> positional;
  TrackOptions options;
  for (size_t i = 1; i < args.size(); ++i) {
    if (args[i] == "--json") {
      json = true;
    } else if (args[i] == "--step") {
      if (i + 1 >= args.size()) return Usage(err, "--step needs a value in metres");
      char* end = nullptr;
      options.step_m = std::strtod(args[i + 1].c_str(), &end);
      if (end != args[i + 1].c_str() + args[i + 1].size()) {
        return Usage(err, "--step value '" + args[i + 1] + "' is not a number");
      }
      ++i;
    } else if (!args[i].empty() && args[i][0] == '-') {
      return Usage(err, "unknown option '" + args[i] + "'");
    } else {
      positional.push_back(args[i]);
    }
  }
  if (args[0] == "list") {
    if (!positional.empty()) return Usage(err, "track list takes no arguments");
    const auto tracks = ListBuiltinTracks();
    if (json) {
      out << "[";
      for (size_t i = 0; i < tracks.size(); ++i) {
        out << (i ? "," : "") << "{\"name\":" << JsonString(tracks[i].name)
            << ",\"kind\":" << JsonString(tracks[i].kind)
            << ",\"description\":" << JsonString(tracks[i].description) << "}";
      }
      out << "]\n";
    } else {
      for (const auto& t : tracks) {
        out << std::left << std::setw(28) << t.name << std::setw(10) << t.kind << t.description
            << "\n";
      }
    }
    return 0;
  }
  if (args[0] != "info") return Usage(err, "unknown subcommand '" + args[0] + "'");
  if (positional.size() != 1) return Usage(err, "track info needs exactly one <file|name>");
  StatusOr<Track> track = LoadTrack(positional[0], options);
  if (!track.ok()) {
    err << "driftlabd: " << track.status().message() << "\n";
    return 1;
  }
  const Track& t = *track;
  const TrackDiagnostics& d = t.diagnostics();
  if (json) {
    std::ostringstream os;
    os << std::setprecision(10);
    os << "{\"name\":" << JsonString(t.name()) << ",\"source\":" << JsonString(t.source())
       << ",\"length_m\":" << t.length_m() << ",\"closed\":" << (t.closed() ? "true" : "false")
       << ",\"input_points\":" << d.input_points << ",\"nodes\":" << t.centreline().num_nodes()
       << ",\"node_spacing_m\":" << t.centreline().node_spacing_m()
       << ",\"min_total_width_m\":" << t.MinTotalWidth()
       << ",\"max_total_width_m\":" << t.MaxTotalWidth()
       << ",\"max_abs_curvature_1pm\":" << t.MaxAbsCurvature()
       << ",\"max_smoothing_shift_m\":" << d.max_smoothing_shift_m
       << ",\"smoothing_length_m\":" << d.smoothing_length_m << "}\n";
    out << os.str();
  } else {
    out << std::fixed << std::setprecision(3);
    out << "name                  " << t.name() << "\n"
        << "source                " << t.source() << "\n"
        << "length                " << t.length_m() << " m\n"
        << "closed                " << (t.closed() ? "yes" : "no") << "\n"
        << "input points          " << d.input_points << "\n"
        << "nodes                 " << t.centreline().num_nodes() << " (every "
        << t.centreline().node_spacing_m() << " m)\n"
        << "total width           " << t.MinTotalWidth() << " .. " << t.MaxTotalWidth() << " m\n"
        << "max |curvature|       " << std::setprecision(5) << t.MaxAbsCurvature() << " 1/m"
        << std::setprecision(3)
        << (t.MaxAbsCurvature() > 1e-9
                ? " (radius " + std::to_string(1.0 / t.MaxAbsCurvature()) + " m)\n"
                : std::string(" (straight)\n"))
        << "max smoothing shift   " << d.max_smoothing_shift_m << " m (smoothing wavelength "
        << d.smoothing_length_m << " m)\n";
  }
  return 0;
}

}  // namespace driftlab
