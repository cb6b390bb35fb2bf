#include "sim/path.h"

#include <gtest/gtest.h>

#include <cmath>

#include "base/angles.h"
#include "sim/builtin_tracks.h"

namespace driftlab {
namespace {

std::vector<Eigen::Vector2d> Circle(double radius, int n) {
  std::vector<Eigen::Vector2d> pts;
  for (int i = 0; i < n; ++i) {
    const double a = 2 * kPi * i / n;
    pts.push_back({radius * std::cos(a), radius * std::sin(a)});
  }
  return pts;
}

TEST(PathTest, CircleMatchesClosedForm) {
  const double r = 50.0;
  StatusOr<Path> path = Path::FromPoints(Circle(r, 400), true, 1.0);
  ASSERT_TRUE(path.ok()) << path.status().ToString();
  EXPECT_NEAR(path->length_m(), 2 * kPi * r, 1e-4);
  EXPECT_LT(path->MaxArcLengthError(), 1e-6);
  for (double s = 0; s < path->length_m(); s += 7.3) {
    const PathPose pose = path->Evaluate(s);
    EXPECT_NEAR(pose.position_m.norm(), r, 1e-5);
    EXPECT_NEAR(pose.curvature_1pm, 1.0 / r, 1e-5);
    // The tangent is perpendicular to the radius, turning left.
    EXPECT_NEAR(WrapAngle(pose.heading_rad - std::atan2(pose.position_m.y(), pose.position_m.x())),
                kPi / 2, 1e-5);
  }
}

TEST(PathTest, ProjectionInvertsFromFrenetWithAndWithoutHint) {
  StatusOr<Path> path = Path::FromPoints(Circle(30.0, 300), true, 0.5);
  ASSERT_TRUE(path.ok());
  double hint = 0.0;
  for (double s = 0; s < path->length_m(); s += 0.37) {
    for (double l : {-5.0, 0.0, 4.0}) {
      const Eigen::Vector2d p = path->FromFrenet(s, l);
      const FrenetPoint global = path->Project(p);
      const FrenetPoint hinted = path->Project(p, hint);
      for (const FrenetPoint& f : {global, hinted}) {
        EXPECT_NEAR(path->DeltaS(s, f.s_m), 0.0, 1e-6) << "s=" << s << " l=" << l;
        EXPECT_NEAR(f.l_m, l, 1e-6);
      }
    }
    hint = s;
  }
}

TEST(PathTest, ProjectionWrapsAcrossZeroOnClosedPaths) {
  StatusOr<Path> path = Path::FromPoints(Circle(20.0, 200), true, 1.0);
  ASSERT_TRUE(path.ok());
  const double len = path->length_m();
  // Hint just before the end, point just after the start: the walk crosses s = 0.
  const Eigen::Vector2d p = path->FromFrenet(0.4, 1.0);
  const FrenetPoint f = path->Project(p, len - 0.6);
  EXPECT_NEAR(f.s_m, 0.4, 1e-6);
  EXPECT_NEAR(f.l_m, 1.0, 1e-6);
  EXPECT_NEAR(path->DeltaS(len - 0.6, 0.4), 1.0, 1e-9);
}

TEST(PathTest, OpenPathClampsAndHasNaturalEnds) {
  std::vector<Eigen::Vector2d> line;
  for (int i = 0; i <= 100; ++i) line.push_back({i * 1.0, 0.0});
  StatusOr<Path> path = Path::FromPoints(line, false, 1.0);
  ASSERT_TRUE(path.ok());
  EXPECT_NEAR(path->length_m(), 100.0, 1e-9);
  EXPECT_EQ(path->WrapS(-5.0), 0.0);
  EXPECT_EQ(path->WrapS(150.0), 100.0);
  const FrenetPoint f = path->Project({42.5, -3.0}, 40.0);
  EXPECT_NEAR(f.s_m, 42.5, 1e-9);
  EXPECT_NEAR(f.l_m, -3.0, 1e-9);
}

// Past an open path's end the projection is the end itself, s = length exactly: the env adds
// the distance beyond the end only from s >= length, so an s one rounding short of it froze the
// distance and the goal was never reached (hairpin-2: "collision after ..., 167.1 m of 167.1 m").
TEST(PathTest, OpenPathProjectsPastItsEndsOntoTheEndsExactly) {
  for (const BuiltinTrackInfo& info : ListBuiltinTracks()) {
    StatusOr<Track> track = LoadBuiltinTrack(info.name);
    ASSERT_TRUE(track.ok()) << info.name << ": " << track.status().ToString();
    if (track->closed()) continue;
    const Path& path = track->centreline();
    const double len = path.length_m();
    const PathPose end = path.Evaluate(len), start = path.Evaluate(0.0);
    const Eigen::Vector2d beyond =
        end.position_m +
        2.0 * Eigen::Vector2d(std::cos(end.heading_rad), std::sin(end.heading_rad));
    const Eigen::Vector2d before =
        start.position_m -
        2.0 * Eigen::Vector2d(std::cos(start.heading_rad), std::sin(start.heading_rad));
    EXPECT_EQ(path.Project(beyond, len - 1.0).s_m, len) << info.name;
    EXPECT_EQ(path.Project(beyond).s_m, len) << info.name;
    EXPECT_EQ(path.Project(before, 1.0).s_m, 0.0) << info.name;
    EXPECT_EQ(path.Project(before).s_m, 0.0) << info.name;
  }
}

TEST(PathTest, RejectsTooFewOrCoincidentPoints) {
  EXPECT_FALSE(Path::FromPoints({{0, 0}, {1, 0}, {2, 0}}, false, 1.0).ok());
  EXPECT_FALSE(Path::FromPoints({{0, 0}, {1, 0}, {1, 0}, {2, 0}}, false, 1.0).ok());
}

}  // namespace
}  // namespace driftlab
