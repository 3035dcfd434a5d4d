/* packmj: batched RK4 of the pack's slide along y_t (the C kernel of packmj/chain.py; same algorithm).
 *
 * For each of B independent problems: suspension theta[9] (a1 a2 a3 b1 b2 b3 c1 c2 c3), pack mass m, forcing
 * A0 and kw on the RK4 half-step grid (2n+1 points), step h, initial state (u, u_dot, w, w_dot), optional soft
 * tissue (k, c, m_c). Outputs on the n+1 step points: u, u_dot, u_ddot, w, w_dot, w_ddot, F_s (force of the
 * suspension on the pack along y_t). See chain.py for the equations.
 */
#include <math.h>
#include "suspension.h"

#define U_LIMIT 0.5

int packmj_chain_abi(void) { return 1; }

#define cubic packmj_signed_cubic
#define solve packmj_solve_cubic

static void accel(const double *th, double m, double A0, double kw, double u, double v, double w, double wd,
                  const double *tis, double *udd, double *wdd, double *Fs) {
    double E = cubic(th[0], th[1], th[2], u), D = cubic(th[3], th[4], th[5], v);
    if (!tis) {
        *udd = solve(-(E + D) - m * (A0 - kw * u), m + th[6], th[7], th[8]);
        *wdd = 0.0;
        *Fs = -(E + D + cubic(th[6], th[7], th[8], *udd));
        return;
    }
    double kt = tis[0], ct = tis[1], mc = tis[2];
    double mr = m * mc / (m + mc), T = kt * w + ct * wd;
    *udd = solve(-(E + D) + mr * (kw * u + T / mc), mr + th[6], th[7], th[8]);
    *Fs = -(E + D + cubic(th[6], th[7], th[8], *udd));
    *wdd = (-T - *Fs) / mc - A0 + kw * w;
}

/* out: 7 blocks of B*(n+1) doubles (u, v, udd, w, wd, wdd, Fs), block k member b at out[(k*B + b)*(n+1) + i].
 * kw may be NULL (zero); tissue may be NULL (none) else B*3. Returns the number of diverged members. */
int packmj_chain(int B, int n, const double *theta, const double *mass, const double *A0, const double *kw,
                 const double *h, const double *x0, const double *tissue, double *out, int *diverged) {
    int nd = 0;
    long N1 = (long)n + 1, N2 = 2L * n + 1;
    for (int b = 0; b < B; ++b) {
        const double *th = theta + 9L * b, *F = A0 + N2 * b, *K = kw ? kw + N2 * b : 0;
        const double *tis = tissue ? tissue + 3L * b : 0;
        double m = mass[b], hb = h[b], hh = 0.5 * hb;
        double u = x0[4L * b], v = x0[4L * b + 1], w = tis ? x0[4L * b + 2] : 0.0, wd = tis ? x0[4L * b + 3] : 0.0;
        double *o[7];
        for (int k = 0; k < 7; ++k) o[k] = out + ((long)k * B + b) * N1;
        diverged[b] = 0;
        for (long i = 0; i <= n; ++i) {
            long j = 2 * i;
            double a1u, a1w, Fs;
            accel(th, m, F[j], K ? K[j] : 0.0, u, v, w, wd, tis, &a1u, &a1w, &Fs);
            o[0][i] = u; o[1][i] = v; o[2][i] = a1u; o[3][i] = w; o[4][i] = wd; o[5][i] = a1w; o[6][i] = Fs;
            if (i == n) break;
            double a2u, a2w, a3u, a3w, a4u, a4w, dum;
            double u2 = u + hh * v, v2 = v + hh * a1u, w2 = w + hh * wd, wd2 = wd + hh * a1w;
            accel(th, m, F[j + 1], K ? K[j + 1] : 0.0, u2, v2, w2, wd2, tis, &a2u, &a2w, &dum);
            double u3 = u + hh * v2, v3 = v + hh * a2u, w3 = w + hh * wd2, wd3 = wd + hh * a2w;
            accel(th, m, F[j + 1], K ? K[j + 1] : 0.0, u3, v3, w3, wd3, tis, &a3u, &a3w, &dum);
            double u4 = u + hb * v3, v4 = v + hb * a3u, w4 = w + hb * wd3, wd4 = wd + hb * a3w;
            accel(th, m, F[j + 2], K ? K[j + 2] : 0.0, u4, v4, w4, wd4, tis, &a4u, &a4w, &dum);
            u += hb / 6.0 * (v + 2 * v2 + 2 * v3 + v4);
            v += hb / 6.0 * (a1u + 2 * a2u + 2 * a3u + a4u);
            if (tis) {
                w += hb / 6.0 * (wd + 2 * wd2 + 2 * wd3 + wd4);
                wd += hb / 6.0 * (a1w + 2 * a2w + 2 * a3w + a4w);
            }
            if (!(fabs(u) <= U_LIMIT)) {
                if (!diverged[b]) ++nd;
                diverged[b] = 1;
                u = 0.0; v = 0.0;
            }
        }
    }
    return nd;
}
