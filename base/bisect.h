// Bisection root finding, for the independent reference solutions of the tests (steady states,
// equilibria) and anything else that needs a robust 1-D solve.
#ifndef DRIFTLAB_BASE_BISECT_H_
#define DRIFTLAB_BASE_BISECT_H_

#include <functional>

namespace driftlab {

// Finds x in [lo, hi] with f(x) = 0 to machine precision (100 halvings). False, and *root
// untouched, when f(lo) and f(hi) have the same sign.
inline bool Bisect(const std::function<double(double)>& f, double lo, double hi, double* root) {
  double flo = f(lo);
  if (flo * f(hi) > 0) return false;
  for (int i = 0; i < 100; ++i) {
    const double mid = 0.5 * (lo + hi), fm = f(mid);
    if ((fm < 0) == (flo < 0)) {
      lo = mid;
      flo = fm;
    } else {
      hi = mid;
    }
  }
  *root = 0.5 * (lo + hi);
  return true;
}

}  // namespace driftlab

#endif  // DRIFTLAB_BASE_BISECT_H_
