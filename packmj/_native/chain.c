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

int packmj_chain_abi(void) { return 2; }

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

/* ------------------------------------------------------------------------------------------- with effects
 * State (u, v, w, wd, z, zd): suspension slide u, tissue deflection w (y_t), lateral slide z (z_t); the pack
 * slides s = w + u along y_t. Forcing F: 12 rows of 2n+1 half-step values shared by all members, in the order
 * of chain.FORCING_ROWS (A0 kw Ayz Ox C0 Czs kz B0 Bs Bz Oy Oz). Equations: chain.py, "With effects". */
enum { F_A0, F_KW, F_AYZ, F_OX, F_C0, F_CZS, F_KZ, F_B0, F_BS, F_BZ, F_OY, F_OZ, NFORCE };

static void accel_fx(const double *th, double m, const double *F, long j, long N2, const double *e, int tissue,
                     int lateral, const double *x, double *a, double *Fs_out) {
    double f[NFORCE];
    for (int k = 0; k < NFORCE; ++k) f[k] = F[k * N2 + j];
    double u = x[0], v = x[1], w = x[2], wd = x[3], z = x[4], zd = x[5];
    double s = w + u, sd = wd + v;
    double E = cubic(th[0], th[1], th[2], u), D = cubic(th[3], th[4], th[5], v);
    double Fx = m * (f[F_B0] + f[F_BS] * s + f[F_BZ] * z + 2.0 * f[F_OY] * zd - 2.0 * f[F_OZ] * sd);
    double Fl = packmj_law_extra(e, u, v, Fx);
    double Y = f[F_AYZ] * z - 2.0 * f[F_OX] * zd;
    double udd, wdd = 0.0, Fs;
    if (!tissue) {
        udd = solve(-(E + D) + Fl - m * (f[F_A0] - f[F_KW] * u + Y), m + th[6], th[7], th[8]);
        Fs = -(E + D + cubic(th[6], th[7], th[8], udd)) + Fl;
    } else {
        double mc = e[PACKMJ_MC], mr = m * mc / (m + mc), T = e[PACKMJ_KT] * w + e[PACKMJ_CT] * wd;
        udd = solve(-(E + D) + Fl + mr * (f[F_KW] * u - Y + T / mc), mr + th[6], th[7], th[8]);
        Fs = -(E + D + cubic(th[6], th[7], th[8], udd)) + Fl;
        wdd = (-T - Fs) / mc - f[F_A0] + f[F_KW] * w;
    }
    double zdd = 0.0;
    if (lateral)
        zdd = -(e[PACKMJ_KZ] * z + e[PACKMJ_CZ] * zd) / m - (f[F_C0] + f[F_CZS] * s - f[F_KZ] * z + 2.0 * f[F_OX] * sd);
    a[0] = v; a[1] = udd; a[2] = wd; a[3] = wdd; a[4] = zd; a[5] = zdd;
    if (Fs_out) *Fs_out = Fs;
}

/* out: 10 blocks of B*(n+1) doubles (u v udd w wd wdd z zd zdd Fs). Returns the number of diverged members. */
int packmj_chain_fx(int B, int n, const double *theta, const double *mass, const double *F, double h,
                    const double *x0, const double *efx, int tissue, int lateral, double *out, int *diverged) {
    int nd = 0;
    long N1 = (long)n + 1, N2 = 2L * n + 1;
    for (int b = 0; b < B; ++b) {
        const double *th = theta + 9L * b, *e = efx + (long)PACKMJ_NEFX * b;
        double m = mass[b], x[6], k1[6], k2[6], k3[6], k4[6], y[6], Fs;
        for (int i = 0; i < 6; ++i) x[i] = x0[6L * b + i];
        double *o[10];
        for (int k = 0; k < 10; ++k) o[k] = out + ((long)k * B + b) * N1;
        diverged[b] = 0;
        for (long i = 0; i <= n; ++i) {
            long j = 2 * i;
            accel_fx(th, m, F, j, N2, e, tissue, lateral, x, k1, &Fs);
            o[0][i] = x[0]; o[1][i] = x[1]; o[2][i] = k1[1]; o[3][i] = x[2]; o[4][i] = x[3]; o[5][i] = k1[3];
            o[6][i] = x[4]; o[7][i] = x[5]; o[8][i] = k1[5]; o[9][i] = Fs;
            if (i == n) break;
            for (int q = 0; q < 6; ++q) y[q] = x[q] + 0.5 * h * k1[q];
            accel_fx(th, m, F, j + 1, N2, e, tissue, lateral, y, k2, 0);
            for (int q = 0; q < 6; ++q) y[q] = x[q] + 0.5 * h * k2[q];
            accel_fx(th, m, F, j + 1, N2, e, tissue, lateral, y, k3, 0);
            for (int q = 0; q < 6; ++q) y[q] = x[q] + h * k3[q];
            accel_fx(th, m, F, j + 2, N2, e, tissue, lateral, y, k4, 0);
            for (int q = 0; q < 6; ++q) x[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]);
            if (!(fabs(x[0] + x[2]) <= U_LIMIT && fabs(x[4]) <= U_LIMIT)) {
                if (!diverged[b]) ++nd;
                diverged[b] = 1;
                for (int q = 0; q < 6; ++q) x[q] = 0.0;
            }
        }
    }
    return nd;
}
