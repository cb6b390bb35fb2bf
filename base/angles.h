// Angle helpers shared by the simulator, planner and trainer.
#ifndef DRIFTLAB_BASE_ANGLES_H_
#define DRIFTLAB_BASE_ANGLES_H_

#include <cmath>

namespace driftlab {

constexpr double kPi = 3.14159265358979323846;
constexpr double kDegPerRad = 180.0 / kPi;

// Wraps an angle into (-pi, pi].
inline double WrapAngle(double a_rad) {
  double w = std::remainder(a_rad, 2.0 * kPi);
  if (w <= -kPi) w += 2.0 * kPi;
  return w;
}

inline double DegToRad(double deg) { return deg / kDegPerRad; }
inline double RadToDeg(double rad) { return rad * kDegPerRad; }

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_ANGLES_H_
