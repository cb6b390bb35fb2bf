// Property-based fuzz test of the track file pipeline (Track::FromCsvText), the path an uploaded
// CSV of up to 8 MiB takes from any client. A fixed seed and a fixed budget (kMaxInputs inputs or
// kBudgetS seconds, whichever comes first) keep it deterministic in what it tries and bounded in
// time for CI. Every input must end, within kMaxOneInputS, either in a track that satisfies the
// invariants below or in INVALID_ARGUMENT with a message in the documented `file:line: problem`
// form (docs/tracks.md) that names a real line, the right column and a known problem, and never
// echoes its input whole. A failing input is written to the test's temp dir for replay.
#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <ctime>
#include <fstream>
#include <functional>
#include <iostream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "base/angles.h"
#include "sim/builtin_tracks.h"
#include "sim/track.h"
#include "sim/track_fuzz_checks.h"

namespace driftlab {
namespace {

using track_fuzz::CheckError;
using track_fuzz::CheckTrack;
using track_fuzz::Fields;
using track_fuzz::SplitLines;

constexpr uint64_t kSeed = 0x13d71f7ab0013ULL;
constexpr int kMaxInputs = 20000;
constexpr double kBudgetS = 5.0;
// Under AddressSanitizer everything runs ~10 times slower.
#if defined(__SANITIZE_ADDRESS__)
constexpr double kSlowdown = 10.0;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
constexpr double kSlowdown = 10.0;
#else
constexpr double kSlowdown = 1.0;
#endif
#else
constexpr double kSlowdown = 1.0;
#endif
// No single input may take more CPU time (the longest legal tracks, near 200 km, take up to 2 s).
constexpr double kMaxOneInputS = 4.0 * kSlowdown;
constexpr const char* kSource = "fuzz.csv";

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}
// This thread's CPU time: what one input costs, whatever else the machine runs (a wall-clock
// limit failed on a loaded 2-core machine: 4.4 s of wall time for ~2 s of work).
double ThreadCpuNow() {
  timespec t{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
  return static_cast<double>(t.tv_sec) + 1e-9 * static_cast<double>(t.tv_nsec);
}

// Deterministic on every platform: only the engine's raw output is used (std distributions
// differ between standard libraries).
class Rng {
 public:
  explicit Rng(uint64_t seed) : g_(seed) {}
  uint64_t Below(uint64_t n) { return n == 0 ? 0 : g_() % n; }
  int Int(int lo, int hi) {
    return lo + static_cast<int>(Below(static_cast<uint64_t>(hi - lo + 1)));
  }
  double Uniform() { return static_cast<double>(g_() >> 11) * 0x1.0p-53; }
  bool Chance(double p) { return Uniform() < p; }
  template <typename T>
  const T& Pick(const std::vector<T>& v) {
    return v[Below(v.size())];
  }

 private:
  std::mt19937_64 g_;
};

std::string JoinLines(const std::vector<std::string>& lines, const char* eol = "\n") {
  std::string out;
  for (const std::string& l : lines) out += l + eol;
  return out;
}

// Runs one input through the pipeline and checks the outcome; returns the outcome (OK when the
// track was accepted). The seconds it took go to `*seconds` when given.
Status RunOne(const std::string& text, const std::string& what, const TrackOptions& options = {},
              double* seconds = nullptr) {
  const double t0 = ThreadCpuNow();
  StatusOr<Track> t = Track::FromCsvText(text, kSource, "fuzz", options);
  const double dt = ThreadCpuNow() - t0;
  if (seconds) *seconds = dt;
  std::string why = t.ok() ? CheckTrack(text, *t, options) : CheckError(text, t.status(), kSource);
  if (dt > kMaxOneInputS) why += "took " + std::to_string(dt) + " s; ";
  if (!why.empty()) {
    const std::string path = ::testing::TempDir() + "/track_fuzz_failure.csv";
    std::ofstream(path, std::ios::binary) << text;
    std::string m = t.ok() ? "OK" : t.status().message();
    if (m.size() > 300) m = m.substr(0, 300) + "...";
    ADD_FAILURE() << what << ": " << why << "\n  outcome: " << m << "\n  input (" << text.size()
                  << " bytes) saved to " << path;
  }
  return t.status();
}

// ---- Inputs ----

std::string Num(double v, int precision = 10) {
  std::ostringstream os;
  os.precision(precision);
  os << v;
  return os.str();
}

std::string PointsCsv(const std::vector<Eigen::Vector2d>& pts, double wr = 4.0, double wl = 4.0) {
  std::string out;
  for (const Eigen::Vector2d& p : pts) {
    out += Num(p.x()) + "," + Num(p.y()) + "," + Num(wr) + "," + Num(wl) + "\n";
  }
  return out;
}

std::vector<Eigen::Vector2d> Circle(double radius, int n) {
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < n; ++i) {
    const double a = 2 * kPi * i / n;
    pts.emplace_back(radius * std::cos(a), radius * std::sin(a));
  }
  return pts;
}

// Small well-formed tracks (cheap to run through the whole pipeline) and every shipped file.
std::vector<std::string> Seeds() {
  std::vector<std::string> seeds = {
      "# a circle\nx_m,y_m,w_tr_right_m,w_tr_left_m\n" + PointsCsv(Circle(30.0, 40)),
      PointsCsv(Circle(60.0, 24), 5.0, 3.0),
      "0,0,5,5\n50,0,5,5\n100,0,5,5\n150,0,5,5\n",  // Open straight.
      "0,0,4,4\n80,0,4,4\n100,20,4,4\n100,80,4,4\n80,100,4,4\n0,100,4,4\n-20,80,4,4\n-20,20,4,"
      "4\n0,0,4,4\n",  // Rounded square, explicitly closed.
  };
  for (const BuiltinTrackInfo& info : ListBuiltinTracks()) {
    if (info.kind != "file") continue;
    StatusOr<std::string> csv = BuiltinTrackCsv(info.name);
    if (csv.ok()) seeds.push_back(*csv);
  }
  return seeds;
}

const std::vector<std::string> kTokens = {
    "nan",
    "NaN",
    "-nan",
    "inf",
    "-inf",
    "infinity",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "-0",
    "0",
    "0.0",
    "-1",
    "-5",
    "1e6",
    "1000000.0001",
    "-999999.999",
    "999.999",
    "1000.0001",
    "1e3",
    "0x10",
    "0X1p3",
    "",
    " ",
    "+",
    "-",
    ".",
    "e5",
    "1e",
    "1e+",
    "--1",
    "1..2",
    "1,2",
    "1;2",
    "\t3",
    "1 2",
    "'4'",
    "\"4\"",
    "\xd9\xa1",
    "\xef\xbb\xbf"
    "1",
    "1e-9",
    "4.9e-324",
    "123456789012345678901234567890",
    "0.000000000000000000000000000000000000001",
    "00000000000000000000000000000000001",
    "#",
    "x_m",
};

// One random mutation of `text`.
std::string Mutate(Rng& rng, std::string text) {
  std::vector<std::string> lines = SplitLines(text);
  auto line_index = [&] {
    return lines.empty() ? 0 : static_cast<size_t>(rng.Below(lines.size()));
  };
  switch (rng.Below(20)) {
    case 0: {  // Bit flips.
      for (int k = rng.Int(1, 8); k > 0 && !text.empty(); --k) {
        text[rng.Below(text.size())] ^= static_cast<char>(1u << rng.Below(8));
      }
      return text;
    }
    case 1:  // Truncation.
      return text.substr(0, rng.Below(text.size() + 1));
    case 2: {  // Duplicated line (a repeated point when adjacent).
      if (lines.empty()) return text;
      const size_t i = line_index();
      lines.insert(lines.begin() + (rng.Chance(0.5) ? i : line_index()), lines[i]);
      return JoinLines(lines);
    }
    case 3: {  // Deleted lines.
      for (int k = rng.Int(1, 20); k > 0 && !lines.empty(); --k)
        lines.erase(lines.begin() + line_index());
      return JoinLines(lines);
    }
    case 4: {  // A field replaced by a special token.
      for (int k = rng.Int(1, 3); k > 0 && !lines.empty(); --k) {
        std::string& l = lines[line_index()];
        std::vector<std::string> f = Fields(l);
        f[rng.Below(f.size())] = rng.Pick(kTokens);
        l.clear();
        for (size_t j = 0; j < f.size(); ++j) l += (j ? "," : "") + f[j];
      }
      return JoinLines(lines);
    }
    case 5: {  // Numbers scaled: huge, tiny, negative.
      const double scale =
          rng.Pick(std::vector<double>{1e-6, 1e-3, 0.01, -1.0, 10.0, 1e3, 1e5, 1e7});
      const bool widths = rng.Chance(0.3);
      for (std::string& l : lines) {
        std::vector<std::string> f = Fields(l);
        if (f.size() < 4) continue;
        l.clear();
        for (size_t j = 0; j < f.size(); ++j) {
          char* end = nullptr;
          const double v = std::strtod(f[j].c_str(), &end);
          const bool scaled = (j >= 2) == widths && j < 4 && !f[j].empty() && *end == '\0';
          l += (j ? "," : "") + (scaled ? Num(v * scale, 17) : f[j]);
        }
      }
      return JoinLines(lines);
    }
    case 6: {  // Extra columns.
      for (std::string& l : lines) {
        if (rng.Chance(0.5)) l += rng.Chance(0.5) ? ",1,2,3" : ",";
      }
      return JoinLines(lines);
    }
    case 7:  // CRLF, lone CR, or mixed line ends.
      return JoinLines(lines, rng.Pick(std::vector<const char*>{"\r\n", "\r", "\n\r", "\n\n"}));
    case 8: {  // A very long line.
      if (lines.empty()) return text;
      const size_t len = rng.Below(200000);
      const char c = rng.Pick(std::vector<char>{'0', '1', ',', ' ', 'a', '#', '9', '.'});
      lines[line_index()] += std::string(len, c);
      return JoinLines(lines);
    }
    case 9: {  // A point repeated or moved by less than a millimetre (zero-length segments).
      if (lines.size() < 2) return text;
      const size_t i = line_index();
      std::vector<std::string> f = Fields(lines[i]);
      if (f.size() < 4) return text;
      const double x = std::strtod(f[0].c_str(), nullptr) + (rng.Uniform() - 0.5) * 2e-3;
      lines.insert(lines.begin() + i + 1, Num(x, 17) + "," + f[1] + "," + f[2] + "," + f[3]);
      return JoinLines(lines);
    }
    case 10: {  // Two points swapped: usually a self-intersection.
      if (lines.size() < 2) return text;
      const size_t i = line_index(), j = line_index();  // Sequenced: the same on every compiler.
      std::swap(lines[i], lines[j]);
      return JoinLines(lines);
    }
    case 11: {  // Lines reversed (driving direction) or rotated (start point).
      if (rng.Chance(0.5)) {
        std::reverse(lines.begin(), lines.end());
      } else if (!lines.empty()) {
        std::rotate(lines.begin(), lines.begin() + line_index(), lines.end());
      }
      return JoinLines(lines);
    }
    case 12: {  // Random bytes spliced in.
      const size_t at = rng.Below(text.size() + 1);
      std::string junk(rng.Below(64), '\0');
      for (char& c : junk) c = static_cast<char>(rng.Below(256));
      return text.insert(at, junk);
    }
    case 13: {  // Comments, blank lines, headers and a BOM in odd places.
      const std::vector<std::string> extra = {
          "# comment",           "",  "   ",         "x_m,y_m,w_tr_right_m,w_tr_left_m",
          "\xef\xbb\xbfx_m,y_m", "#", " # indented", ",,,"};
      for (int k = rng.Int(1, 4); k > 0; --k) {
        const size_t at = lines.empty() ? 0 : line_index();
        lines.insert(lines.begin() + at, rng.Pick(extra));
      }
      return JoinLines(lines);
    }
    case 14: {  // Keep only the first few points: 0 to 5.
      lines.resize(std::min(lines.size(), static_cast<size_t>(rng.Below(6))));
      return JoinLines(lines);
    }
    case 15: {  // Every point repeated k times, or every other point dropped.
      std::vector<std::string> out;
      const int k = rng.Int(0, 3);
      for (size_t i = 0; i < lines.size(); ++i) {
        if (k == 0 && i % 2) continue;
        for (int j = 0; j < std::max(k, 1); ++j) out.push_back(lines[i]);
      }
      return JoinLines(out);
    }
    case 16: {  // Widths made tiny or huge on a stretch.
      const std::string w =
          rng.Pick(std::vector<std::string>{"1e-300", "1e-6", "0.5", "60", "999"});
      const size_t a = line_index(), b = std::min(lines.size(), a + rng.Below(50));
      for (size_t i = a; i < b; ++i) {
        std::vector<std::string> f = Fields(lines[i]);
        if (f.size() < 4) continue;
        f[rng.Chance(0.5) ? 2 : 3] = w;
        lines[i] = f[0] + "," + f[1] + "," + f[2] + "," + f[3];
      }
      return JoinLines(lines);
    }
    case 17: {  // Whitespace around fields.
      for (std::string& l : lines) {
        if (rng.Chance(0.3)) {
          std::string o;
          for (char c : l) o += c == ',' ? std::string(" \t, ") : std::string(1, c);
          l = o;
        }
      }
      return JoinLines(lines);
    }
    case 18: {  // A point far away (a spike).
      if (lines.empty()) return text;
      const size_t at = line_index();
      const double x = (rng.Uniform() - 0.5) * 2e6, y = (rng.Uniform() - 0.5) * 2e6;
      lines.insert(lines.begin() + at, Num(x) + "," + Num(y) + ",3,3");
      return JoinLines(lines);
    }
    default: {  // The file twice (a second lap on top of the first).
      return text + text;
    }
  }
}

std::string RandomBytes(Rng& rng) {
  // Mostly the format's own alphabet, so that some inputs get past the first line.
  static const std::string kAlphabet = "0123456789,.,-e\n\n#nai \r+x";
  std::string s(rng.Below(3000), '\0');
  const bool raw = rng.Chance(0.3);
  for (char& c : s)
    c = raw ? static_cast<char>(rng.Below(256)) : kAlphabet[rng.Below(kAlphabet.size())];
  return s;
}

TEST(TrackFuzzTest, RandomAndMutatedInputsEndInATrackOrALocatedError) {
  Rng rng(kSeed);
  const std::vector<std::string> seeds = Seeds();
  ASSERT_GE(seeds.size(), 10u);
  const double start = Now();
  int inputs = 0, accepted = 0;
  double slowest_s = 0.0;
  std::string slowest;
  for (; inputs < kMaxInputs && Now() - start < kBudgetS; ++inputs) {
    std::string text;
    std::string what;
    if (rng.Chance(0.15)) {
      text = RandomBytes(rng);
      what = "random bytes #" + std::to_string(inputs);
    } else {
      // Small seeds most of the time: they run through the whole pipeline in well under 1 ms.
      const size_t seed = rng.Chance(0.7) ? rng.Below(4) : rng.Below(seeds.size());
      text = seeds[seed];
      const int mutations = rng.Int(1, 3);
      for (int k = 0; k < mutations; ++k) text = Mutate(rng, text);
      what = "input #" + std::to_string(inputs) + " (seed " + std::to_string(seed) + ", " +
             std::to_string(mutations) + " mutations)";
    }
    double dt = 0.0;
    accepted += RunOne(text, what, {}, &dt).ok();
    if (::testing::Test::HasFailure()) break;  // One saved input is enough.
    if (dt > slowest_s) {
      slowest_s = dt;
      slowest = what + ", " + std::to_string(text.size()) + " bytes";
    }
  }
  std::cout << "[ fuzz ] " << inputs << " inputs (" << accepted << " accepted) in " << Now() - start
            << " s; slowest " << slowest_s << " s: " << slowest << "\n";
  EXPECT_GT(inputs, 500);
}

// Inputs built on purpose: the sizes and shapes the random ones rarely reach.
TEST(TrackFuzzTest, StructuredEdgeCasesEndInATrackOrALocatedError) {
  const std::vector<Eigen::Vector2d> square = {{0, 0}, {100, 0}, {100, 100}, {0, 100}};
  RunOne("", "empty");
  RunOne("x_m,y_m,w_tr_right_m,w_tr_left_m\n", "header only");
  for (int n = 1; n <= 4; ++n) {
    RunOne(PointsCsv({square.begin(), square.begin() + n}), std::to_string(n) + " points");
  }
  RunOne(PointsCsv({{0, 0}, {0, 0}, {0, 0}, {0, 0}, {0, 0}}), "one point five times");
  RunOne(PointsCsv({{0, 0}, {100, 0}, {100, 0}, {100, 100}, {0, 100}}), "zero-length segment");
  RunOne(PointsCsv({{0, 0}, {100, 100}, {100, 0}, {0, 100}}), "figure of eight");
  RunOne(PointsCsv({{0, 0}, {100, 0}, {200, 0}, {100, 0}}), "folding back on itself");
  std::string crlf = PointsCsv(Circle(40, 50));
  for (size_t i = crlf.find('\n'); i != std::string::npos; i = crlf.find('\n', i + 2)) {
    crlf.replace(i, 1, "\r\n");
  }
  EXPECT_TRUE(RunOne(crlf, "CRLF line ends").ok());
  // The longest tracks: a 73 km circle (the issue's 73 km track) and one of 190 km from 9.5 MB.
  EXPECT_TRUE(RunOne(PointsCsv(Circle(73000.0 / (2 * kPi), 7300)), "73 km circle").ok());
  std::string big = PointsCsv(Circle(190000.0 / (2 * kPi), 330000));
  ASSERT_LE(big.size(), 10u << 20);
  EXPECT_TRUE(RunOne(big, "190 km circle, " + std::to_string(big.size()) + " bytes").ok());
  RunOne(PointsCsv(Circle(210000.0 / (2 * kPi), 2100)), "210 km circle");
}

// A 1 MiB field was echoed whole in the error, which a gRPC client then gets as RESOURCE_EXHAUSTED
// instead of the INVALID_ARGUMENT.
TEST(TrackRegressionTest, ErrorsDoNotEchoAHugeField) {
  for (const std::string& field :
       {std::string(1 << 20, 'a'), std::string(1 << 20, '9'), std::string(1 << 20, '0') + "1e7"}) {
    const std::string csv = "0,0,5,5\n1," + field + ",5,5\n";
    StatusOr<Track> t = Track::FromCsvText(csv, kSource, "fuzz");
    ASSERT_FALSE(t.ok());
    EXPECT_LE(t.status().message().size(), 300u) << t.status().message().substr(0, 300);
    EXPECT_EQ(CheckError(csv, t.status(), kSource), "") << t.status().message().substr(0, 300);
    EXPECT_NE(t.status().message().find("fuzz.csv:2: field 2 (y_m)"), std::string::npos);
  }
}

// Splitting a line made a string per comma: 8 MiB of commas took 256 MB and 2 to 3 s.
TEST(TrackRegressionTest, LineOfMillionsOfCommasIsSplitCheaply) {
  const std::string csv = "0,0,5,5\n1,2" + std::string(8 << 20, ',') + "\n";
  double dt = 0.0;
  RunOne(csv, "8 MiB of commas", {}, &dt);
  EXPECT_LT(dt, 0.5 * kSlowdown);
}

// A long segment was binned into every grid cell of its bounding box: a 100 km diagonal among
// 30000 2 mm segments took 28 s (quadratic in the points: out of memory at 100000).
TEST(TrackRegressionTest, LongSegmentAmongShortOnesIsCheckedInLinearTime) {
  std::string csv = "0,0,1,1\n70000,70000,1,1\n";
  for (int i = 1; i <= 30000; ++i) csv += Num(70000 + i * 0.002, 12) + ",70000,1,1\n";
  double dt = 0.0;
  const Status s = RunOne(csv, "diagonal among short segments", {}, &dt);
  EXPECT_LT(dt, 3.0 * kSlowdown);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.message().find("too dense"), std::string::npos) << s.message();
}

// A square spiral with 1 um between its 40000 turns puts all 160000 segments into one grid cell:
// 1.3e10 comparisons took 64 s (4 MiB; 8 MiB would take four times that). Now refused, naming
// where, after counting the comparisons and before making them.
TEST(TrackRegressionTest, DenselyPackedSpiralIsRefusedNotHung) {
  std::string csv;
  for (int i = 0; i < 40000; ++i) {
    const double d = i * 4e-6, a = 0.5 - d;
    for (const Eigen::Vector2d& p : {Eigen::Vector2d(d, d), Eigen::Vector2d(a, d),
                                     Eigen::Vector2d(a, a), Eigen::Vector2d(d + 4e-6, a)}) {
      csv += Num(p.x(), 15) + "," + Num(p.y(), 15) + ",1e-9,1e-9\n";
    }
  }
  double dt = 0.0;
  const Status s = RunOne(csv, "dense spiral", {}, &dt);
  EXPECT_LT(dt, 3.0 * kSlowdown);
  EXPECT_NE(s.message().find("fuzz.csv:1: the centreline is too dense"), std::string::npos)
      << s.message();
}

}  // namespace
}  // namespace driftlab
