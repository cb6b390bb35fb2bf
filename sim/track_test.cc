#include "sim/track.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <sstream>

#include "base/angles.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

// A closed circle of `n` points as CSV text, widths 4 m right and 3 m left.
std::string CircleCsv(double radius, int n, double wr = 4.0, double wl = 3.0) {
  std::ostringstream os;
  os << "# x_m,y_m,w_tr_right_m,w_tr_left_m\n";
  os.precision(12);
  for (int i = 0; i < n; ++i) {
    const double a = 2 * kPi * i / n;
    os << radius * std::cos(a) << "," << radius * std::sin(a) << "," << wr << "," << wl << "\n";
  }
  return os.str();
}

std::string WriteTemp(const std::string& name, const std::string& text) {
  const std::string path = ::testing::TempDir() + "/" + name;
  std::ofstream(path) << text;
  return path;
}

// Expects loading `text` to fail with a message that contains every one of `parts`.
void ExpectLoadError(const std::string& file, const std::string& text,
                     const std::vector<std::string>& parts) {
  const std::string path = WriteTemp(file, text);
  StatusOr<Track> track = Track::LoadCsvFile(path);
  ASSERT_FALSE(track.ok()) << file << " loaded but should not";
  EXPECT_EQ(track.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(track.status().message().find(path), std::string::npos) << track.status().message();
  for (const auto& part : parts) {
    EXPECT_NE(track.status().message().find(part), std::string::npos)
        << "message '" << track.status().message() << "' lacks '" << part << "'";
  }
}

TEST(TrackLoaderTest, NonNumericField) {
  ExpectLoadError("nonnumeric.csv", "0,0,5,5\n1,abc,5,5\n2,0,5,5\n3,1,5,5\n",
                  {":2:", "field 2 (y_m)", "not a number", "abc"});
}

TEST(TrackLoaderTest, FewerThanFourColumns) {
  ExpectLoadError("columns.csv", "# header\n0,0,5,5\n1,0,5\n", {":3:", "found 3"});
}

TEST(TrackLoaderTest, NegativeOrZeroWidth) {
  ExpectLoadError("negwidth.csv", "0,0,5,5\n1,0,-1,5\n", {":2:", "w_tr_right_m", "> 0"});
  ExpectLoadError("zerowidth.csv", "0,0,5,5\n1,0,5,0\n", {":2:", "w_tr_left_m", "> 0"});
}

TEST(TrackLoaderTest, NanAndInf) {
  ExpectLoadError("nan.csv", "0,0,5,5\nnan,0,5,5\n", {":2:", "x_m", "not finite"});
  ExpectLoadError("inf.csv", "0,0,5,5\n1,0,inf,5\n", {":2:", "w_tr_right_m", "not finite"});
}

TEST(TrackLoaderTest, TooFewPoints) {
  ExpectLoadError("few.csv", "0,0,5,5\n10,0,5,5\n10,10,5,5\n", {"3 points", "at least 4"});
}

TEST(TrackLoaderTest, RepeatedPoint) {
  ExpectLoadError("repeat.csv", "0,0,5,5\n10,0,5,5\n10,0,5,5\n20,0,5,5\n30,0,5,5\n",
                  {":3:", "repeats the point of line 2"});
}

TEST(TrackLoaderTest, SelfCrossingCentreline) {
  // A figure of eight drawn as a polyline: segment 1-2 crosses segment 3-4.
  ExpectLoadError("eight.csv", "0,0,1,1\n100,100,1,1\n100,0,1,1\n0,100,1,1\n-50,50,1,1\n",
                  {"self-crossing", "between lines 1 and 2", "between lines 3 and 4"});
}

TEST(TrackLoaderTest, BoundariesCrossAfterSmoothing) {
  // A 10 m radius circle with 12 m of free width on the inside: the inner boundary folds over.
  ExpectLoadError("fold.csv", CircleCsv(10.0, 120, 3.0, 12.0), {"folds over", "left"});
  // A stadium whose top straight dips smoothly (corner radius >= 22 m) to 10 m above the bottom
  // straight: with 6 m of width each side the boundaries of the two straights overlap.
  std::ostringstream os;
  for (int i = 0; i < 60; ++i) os << i * 5.0 << ",0,6,6\n";
  for (int i = 0; i < 40; ++i) {
    const double a = -kPi / 2 + kPi * i / 40;
    os << 300 + 50 * std::cos(a) << "," << 50 + 50 * std::sin(a) << ",6,6\n";
  }
  for (int i = 0; i < 150; ++i) {
    const double x = 300 - 2.0 * i;
    const double dip = (x > 50 && x < 250) ? 45 * (1 + std::cos(kPi * (x - 150) / 100)) : 0;
    os << x << "," << 100 - dip << ",6,6\n";
  }
  for (int i = 0; i < 40; ++i) {
    const double a = kPi / 2 + kPi * i / 40;
    os << 50 * std::cos(a) << "," << 50 + 50 * std::sin(a) << ",6,6\n";
  }
  ExpectLoadError("overlap.csv", os.str(), {"boundaries cross"});
}

TEST(TrackLoaderTest, HugeOrTinyTracksAreRefusedNotHung) {
  ExpectLoadError("huge.csv", "0,0,5,5\n1e9,0,5,5\n1e9,1e9,5,5\n0,1e9,5,5\n",
                  {":2:", "beyond +-1e6 m"});
  ExpectLoadError("wide.csv", "0,0,5,5\n100,0,5000,5\n100,100,5,5\n0,100,5,5\n",
                  {":2:", "wider than 1000 m"});
  ExpectLoadError("tiny.csv", "0,0,5,5\n0.002,0,5,5\n0.002,0.002,5,5\n0,0.002,5,5\n",
                  {"long; it needs at least"});
  ExpectLoadError("hex.csv", "0x10,0,5,5\n", {":1:", "not a number"});
}

TEST(TrackLoaderTest, MissingFileIsNotFound) {
  StatusOr<Track> t = Track::LoadCsvFile("/nonexistent/track.csv");
  ASSERT_FALSE(t.ok());
  EXPECT_EQ(t.status().code(), StatusCode::kNotFound);
  EXPECT_NE(t.status().message().find("/nonexistent/track.csv"), std::string::npos);
}

TEST(TrackLoaderTest, InvalidOptionsNameTheField) {
  TrackOptions o;
  o.step_m = -1;
  StatusOr<Track> t = Track::FromCsvText(CircleCsv(50, 100), "mem", "c", o);
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find("step_m"), std::string::npos);
}

TEST(TrackLoaderTest, HeaderRowAndExplicitClosingPointAreAccepted) {
  std::string csv = "x_m,y_m,w_tr_right_m,w_tr_left_m\n" + CircleCsv(40, 80);
  csv += "40,0,4,3\n";  // Repeats the first point: closes the loop explicitly.
  StatusOr<Track> t = Track::FromCsvText(csv, "mem", "c");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_TRUE(t->closed());
  EXPECT_EQ(t->diagnostics().input_points, 80);
}

TEST(TrackTest, CircleGeometryAndWidths) {
  StatusOr<Track> t = Track::FromCsvText(CircleCsv(50.0, 400), "mem", "circle");
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_TRUE(t->closed());
  // The polygon's corners are rounded by at most the stated bound; the circle stays a circle.
  EXPECT_NEAR(t->length_m(), 2 * kPi * 50.0, 0.05);
  EXPECT_LE(t->diagnostics().max_smoothing_shift_m, TrackOptions().max_smoothing_shift_m);
  EXPECT_NEAR(t->MaxAbsCurvature(), 1.0 / 50, 2e-4);
  for (double s = 0; s < t->length_m(); s += 10) {
    EXPECT_NEAR(t->WidthLeft(s) + t->WidthRight(s), 7.0, 1e-6);
    EXPECT_NEAR(t->WidthLeft(s), 3.0, 0.05);
  }
}

TEST(TrackTest, WidthsAreCorrectedForTheSmoothingShift) {
  // A square with sharp corners: smoothing cuts the corners inward; the boundaries stay put, so
  // the inner width shrinks and the outer grows by the same amount.
  std::ostringstream os;
  for (int side = 0; side < 4; ++side) {
    for (int i = 0; i < 40; ++i) {
      const double u = i * 2.5;
      const double x[4] = {u, 100, 100 - u, 0}, y[4] = {0, u, 100, 100 - u};
      os << x[side] << "," << y[side] << ",6,6\n";
    }
  }
  TrackOptions o;
  o.smoothing_length_m = 40;
  o.max_smoothing_shift_m = 3;
  StatusOr<Track> t = Track::FromCsvText(os.str(), "mem", "square", o);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_GT(t->diagnostics().max_smoothing_shift_m, 0.5);
  EXPECT_LE(t->diagnostics().max_smoothing_shift_m, 3.0 + 1e-9);
  // At a corner (s near 100 m) the centreline moved left (inside of a left turn).
  const double s_corner = t->centreline().Project({100, 0}).s_m;
  EXPECT_LT(t->WidthLeft(s_corner), 6.0 - 0.3);
  EXPECT_NEAR(t->WidthLeft(s_corner) + t->WidthRight(s_corner), 12.0, 0.05);
  // The outer boundary point is where the file put it: the raw corner plus 6 m along the
  // outward bisector (the raw polyline's normal at the corner).
  const Eigen::Vector2d outer = t->centreline().FromFrenet(s_corner, -t->WidthRight(s_corner));
  const Eigen::Vector2d expected =
      Eigen::Vector2d(100, 0) + 6 * Eigen::Vector2d(1, -1).normalized();
  EXPECT_LT((outer - expected).norm(), 0.2) << outer.transpose();
}

TEST(TrackTest, ShippedTracksLoadWithBoundedSmoothing) {
  for (const auto& info : ListBuiltinTracks()) {
    if (info.kind != "file") continue;
    StatusOr<Track> t = LoadBuiltinTrack(info.name);
    ASSERT_TRUE(t.ok()) << info.name << ": " << t.status().ToString();
    EXPECT_TRUE(t->closed()) << info.name;
    EXPECT_LE(t->diagnostics().max_smoothing_shift_m, TrackOptions().max_smoothing_shift_m)
        << info.name;
    EXPECT_LT(t->diagnostics().max_arc_length_error, 1e-4) << info.name;
    EXPECT_GT(t->MinTotalWidth(), 1.8) << info.name;
  }
}

TEST(TrackTest, GpsTracksGetContinuousCurvature) {
  // The raw GPS polylines have kinks every ~20 m. After the pipeline the curvature must be
  // continuous at node scale: no jump between neighbouring nodes larger than 0.01 1/m, and no
  // corner tighter than 12 m radius (the tightest real corners are ~20 m).
  for (const char* name : {"willow_springs_big_willow", "nelson_ledges"}) {
    StatusOr<Track> t = LoadBuiltinTrack(name);
    ASSERT_TRUE(t.ok()) << t.status().ToString();
    const Path& c = t->centreline();
    double max_jump = 0.0;
    for (int i = 0; i < c.num_nodes(); ++i) {
      max_jump = std::max(max_jump, std::abs(c.Curvature(c.node_s(i)) -
                                             c.Curvature(c.node_s((i + 1) % c.num_nodes()))));
    }
    EXPECT_LT(max_jump, 0.01) << name;
    EXPECT_LT(t->MaxAbsCurvature(), 1.0 / 12) << name;
  }
}

TEST(TrackTest, FrenetRoundTripWithinOneMillimetreOnEveryShippedTrack) {
  for (const auto& info : ListBuiltinTracks()) {
    StatusOr<Track> t = LoadBuiltinTrack(info.name);
    ASSERT_TRUE(t.ok()) << info.name << ": " << t.status().ToString();
    const Path& c = t->centreline();
    double hint = 0.0, worst = 0.0;
    for (double s = 0; s < t->length_m(); s += 0.731) {
      for (double frac : {-0.95, -0.5, 0.0, 0.5, 0.95}) {
        const double l = frac > 0 ? frac * t->WidthLeft(s) : frac * t->WidthRight(s);
        const Eigen::Vector2d p = c.FromFrenet(s, l);
        const FrenetPoint hinted = c.Project(p, hint);
        const FrenetPoint global = c.Project(p);
        for (const FrenetPoint& f : {hinted, global}) {
          worst = std::max(worst, (c.FromFrenet(f.s_m, f.l_m) - p).norm());
          worst = std::max(worst, std::abs(c.DeltaS(s, f.s_m)));
          worst = std::max(worst, std::abs(f.l_m - l));
        }
      }
      hint = s;
    }
    EXPECT_LT(worst, 1e-3) << info.name;
  }
}

TEST(TrackTest, ToFrenetHeadingErrorAndContains) {
  StatusOr<Track> t = LoadBuiltinTrack("straight");
  ASSERT_TRUE(t.ok());
  const FrenetPose f = t->ToFrenet({50.0, 2.0}, 0.3);
  EXPECT_NEAR(f.s_m, 50.0, 1e-6);
  EXPECT_NEAR(f.l_m, 2.0, 1e-6);
  EXPECT_NEAR(f.heading_error_rad, 0.3, 1e-9);
  EXPECT_TRUE(t->Contains({50.0, 4.9}));
  EXPECT_FALSE(t->Contains({50.0, 5.1}));
  EXPECT_FALSE(t->Contains({-1.0, 0.0}));
  EXPECT_FALSE(t->Contains({201.0, 0.0}));
}

TEST(BuiltinTracksTest, GeneratedCurriculumTracks) {
  StatusOr<Track> straight = LoadBuiltinTrack("straight:length=150,width=4");
  ASSERT_TRUE(straight.ok()) << straight.status().ToString();
  EXPECT_FALSE(straight->closed());
  EXPECT_NEAR(straight->length_m(), 150.0, 1e-6);
  EXPECT_NEAR(straight->MinTotalWidth(), 8.0, 1e-9);

  // Graded hairpins get harder: tighter and turning more.
  double last_curvature = 0.0;
  for (int level = 1; level <= 5; ++level) {
    StatusOr<Track> h = LoadBuiltinTrack("hairpin-" + std::to_string(level));
    ASSERT_TRUE(h.ok()) << level << ": " << h.status().ToString();
    EXPECT_GT(h->MaxAbsCurvature(), last_curvature);
    last_curvature = h->MaxAbsCurvature();
  }
  StatusOr<Track> hp = LoadBuiltinTrack("hairpin:radius=25,angle=90,dir=right");
  ASSERT_TRUE(hp.ok()) << hp.status().ToString();
  const double turn = hp->centreline().Heading(hp->length_m()) - hp->centreline().Heading(0);
  EXPECT_NEAR(turn, -kPi / 2, 1e-3);
  EXPECT_NEAR(hp->length_m(), 120 + 25 * kPi / 2, 0.1);

  StatusOr<Track> chain = LoadBuiltinTrack("hairpin-chain:count=3");
  ASSERT_TRUE(chain.ok()) << chain.status().ToString();
  EXPECT_NEAR(chain->length_m(), 4 * 40 + 3 * 16 * kPi, 0.5);
}

TEST(BuiltinTracksTest, BadNamesAndParameters) {
  StatusOr<Track> unknown = LoadTrack("no_such_track");
  ASSERT_FALSE(unknown.ok());
  EXPECT_EQ(unknown.status().code(), StatusCode::kNotFound);
  EXPECT_NE(unknown.status().message().find("senato"), std::string::npos);  // Lists the names.
  StatusOr<Track> bad_key = LoadBuiltinTrack("hairpin:radius=20,wobble=3");
  ASSERT_FALSE(bad_key.ok());
  EXPECT_NE(bad_key.status().message().find("unknown parameter 'wobble'"), std::string::npos);
  StatusOr<Track> range = LoadBuiltinTrack("hairpin:radius=1");
  ASSERT_FALSE(range.ok());
  EXPECT_NE(range.status().message().find("radius=1"), std::string::npos);
  EXPECT_FALSE(LoadBuiltinTrack("senato:width=3").ok());
  EXPECT_TRUE(LoadBuiltinTrack("LKarting").ok());  // Alias, case-insensitive.
}

}  // namespace
}  // namespace driftlab
