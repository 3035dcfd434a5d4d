/* packmj: the cubic suspension law shared by the compiled drive (drive.c) and the batched integrator (chain.c). */
#ifndef PACKMJ_SUSPENSION_H
#define PACKMJ_SUSPENSION_H
#include <math.h>

/* p3 x^3 + p2 sgn(x) x^2 + p1 x: each line of eq. (7) */
static inline double packmj_signed_cubic(double p1, double p2, double p3, double x) {
  return x * (p1 + p2 * fabs(x) + p3 * x * x);
}

/* Root x of M x + c2 sgn(x) x^2 + c3 x^3 = R (unique for M > 0, c2, c3 >= 0): Newton, monotone from |R|/M. */
static inline double packmj_solve_cubic(double R, double M, double c2, double c3) {
  if (c2 == 0.0 && c3 == 0.0) return R / M;
  double r = fabs(R), y = r / M;
  for (int i = 0; i < 100; i++) {
    double f = ((c3 * y + c2) * y + M) * y - r;
    double df = (3.0 * c3 * y + 2.0 * c2) * y + M;
    double step = f / df;
    y -= step;
    if (step <= 1e-15 * y || step <= 1e-300) break;
  }
  return R < 0 ? -y : y;
}
#endif
