/* packmj: batched RK4 of the pack's slide along y_t (the C kernel of packmj/engines/chain.py; same algorithm).
 *
 * For each of B independent problems: suspension theta[9] (a1 a2 a3 b1 b2 b3 c1 c2 c3), pack mass m, forcing
 * A0 and kw on the RK4 half-step grid (2n+1 points), step h, initial state (u, u_dot, w, w_dot), optional soft
 * tissue (k, c, m_c). Outputs on the n+1 step points: u, u_dot, u_ddot, w, w_dot, w_ddot, F_s (force of the
 * suspension on the pack along y_t). See chain.py for the equations.
 */
#include <math.h>
#include "suspension.h"

#define U_LIMIT PACKMJ_U_LIMIT_M

int packmj_chain_abi(void) { return PACKMJ_ABI; }
double packmj_chain_u_limit(void) { return PACKMJ_U_LIMIT_M; }
int packmj_chain_nefx(void) { return PACKMJ_NEFX; }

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
 * Generalised coordinates q = (u, [w], [z], [phi]): suspension slide u, tissue deflection w (y_t), lateral slide
 * z (z_t), pack roll phi about x_t through a pivot h above the pack CoM. State x = (u, u', w, w', z, z', phi,
 * phi') (absent coordinates stay 0). Kane's equations with the trunk motion prescribed (chain.py, "With
 * effects"): M(q) q'' + b(q, q', trunk) = Q(q, q') - e_u g(u''). Trunk kinematics per half-step point: 12 rows
 * (a_t, w, al, g: trunk axes), and 12 more for the normal force of the friction (the same or low-passed). */
#define FL_TISSUE PACKMJ_FL_TISSUE
#define FL_LATERAL PACKMJ_FL_LATERAL
#define FL_ROLL PACKMJ_FL_ROLL

static void cross(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* a_t + al x r + w x (w x r) + 2 w x rd (+ quad) - g, from kinematic rows k[12] */
static void accel0(const double *k, const double *r, const double *rd, const double *quad, double *out) {
    double t1[3], t2[3], t3[3];
    cross(k + 6, r, t1);
    cross(k + 3, r, t2);
    cross(k + 3, t2, t3);
    cross(k + 3, rd, t2);
    for (int i = 0; i < 3; ++i) out[i] = k[i] + t1[i] + t3[i] + 2.0 * t2[i] + (quad ? quad[i] : 0.0) - k[9 + i];
}

/* Solve A y = rhs (n <= 4; A symmetric positive definite), Gaussian elimination on copies. */
static void solve_small(int n, const double A_in[4][4], const double *rhs, double *y) {
    double A[4][4], b[4];
    for (int i = 0; i < n; ++i) { b[i] = rhs[i]; for (int j = 0; j < n; ++j) A[i][j] = A_in[i][j]; }
    for (int col = 0; col < n; ++col)
        for (int r = col + 1; r < n; ++r) {
            double f = A[r][col] / A[col][col];
            for (int j = col; j < n; ++j) A[r][j] -= f * A[col][j];
            b[r] -= f * b[col];
        }
    for (int i = n - 1; i >= 0; --i) {
        for (int j = i + 1; j < n; ++j) b[i] -= A[i][j] * y[j];
        y[i] = b[i] / A[i][i];
    }
}

static void accel_fx(const double *th, double m, const double *geom, const double *kin, const double *kinN,
                     const double *e, int flags, const double *x, double *a, double *Fs_out) {
    const double *d = geom, *J = geom + 3;
    double u = x[0], v = x[1], w = x[2], wd = x[3], z = x[4], zd = x[5], ph = x[6], phd = x[7];
    int tis = flags & FL_TISSUE, lat = flags & FL_LATERAL, rol = flags & FL_ROLL;
    double hp = rol ? e[PACKMJ_HROLL] : 0.0, cp = cos(ph), sp = sin(ph);
    double r[3] = {d[0], d[1] + w + u + hp * (1.0 - cp), d[2] + z - hp * sp};
    double rd[3] = {0.0, wd + v + hp * sp * phd, zd - hp * cp * phd};
    double quad[3] = {0.0, hp * cp * phd * phd, hp * sp * phd * phd};
    double a0[3], aN[3];
    accel0(kin, r, rd, quad, a0);
    /* coordinates and their partial velocities */
    int nc = 0, iw = -1, iz = -1, ip = -1;
    double V[4][3] = {{0.0, 1.0, 0.0}};
    nc = 1;
    if (tis) { iw = nc; V[nc][0] = 0.0; V[nc][1] = 1.0; V[nc][2] = 0.0; nc++; }
    if (lat) { iz = nc; V[nc][0] = 0.0; V[nc][1] = 0.0; V[nc][2] = 1.0; nc++; }
    if (rol) { ip = nc; V[nc][0] = 0.0; V[nc][1] = hp * sp; V[nc][2] = -hp * cp; nc++; }
    double M[4][4], rhs[4];
    for (int i = 0; i < nc; ++i) {
        for (int j = 0; j < nc; ++j) M[i][j] = m * (V[i][0] * V[j][0] + V[i][1] * V[j][1] + V[i][2] * V[j][2]);
        rhs[i] = -m * (V[i][0] * a0[0] + V[i][1] * a0[1] + V[i][2] * a0[2]);
    }
    M[0][0] += th[6];
    double E = cubic(th[0], th[1], th[2], u), D = cubic(th[3], th[4], th[5], v);
    double Fx = 0.0;
    if (e[PACKMJ_MU] != 0.0) { accel0(kinN, r, rd, quad, aN); Fx = m * aN[0]; }
    double Fl = packmj_law_extra(e, u, v, Fx);
    rhs[0] += Fl - E - D;
    if (tis) {
        double mc = e[PACKMJ_MC], rc[3] = {d[0], d[1] + w, d[2]}, rcd[3] = {0.0, wd, 0.0}, ac[3];
        accel0(kin, rc, rcd, 0, ac);
        M[iw][iw] += mc;
        rhs[iw] += -(e[PACKMJ_KT] * w + e[PACKMJ_CT] * wd) - mc * ac[1];
    }
    if (lat) rhs[iz] += -(e[PACKMJ_KZ] * z + e[PACKMJ_CZ] * zd);
    if (rol) {
        /* rotational row: e_x . (J_t (al + phd w x e_x) + w_p x J_t w_p), J_t = Rx(phi) J Rx(phi)^T, w_p = w + phd e_x */
        double R[3][3] = {{1, 0, 0}, {0, cp, -sp}, {0, sp, cp}}, Jt[3][3], tmp[3][3];
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) {
                tmp[i][j] = 0.0;
                for (int k = 0; k < 3; ++k) tmp[i][j] += R[i][k] * J[3 * k + j];
            }
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j) {
                Jt[i][j] = 0.0;
                for (int k = 0; k < 3; ++k) Jt[i][j] += tmp[i][k] * R[j][k];
            }
        const double *wv = kin + 3, *al = kin + 6;
        double ex[3] = {1.0, 0.0, 0.0}, wxe[3], wp[3] = {wv[0] + phd, wv[1], wv[2]}, q1[3], Jw[3], gy[3];
        cross(wv, ex, wxe);
        for (int i = 0; i < 3; ++i) q1[i] = al[i] + phd * wxe[i];
        for (int i = 0; i < 3; ++i) Jw[i] = Jt[i][0] * wp[0] + Jt[i][1] * wp[1] + Jt[i][2] * wp[2];
        cross(wp, Jw, gy);
        double bias = Jt[0][0] * q1[0] + Jt[0][1] * q1[1] + Jt[0][2] * q1[2] + gy[0];
        M[ip][ip] += Jt[0][0];
        rhs[ip] += -(e[PACKMJ_KR] * ph + e[PACKMJ_CR] * phd) - bias;
    }
    double y[4], vv[4], eu[4] = {1.0, 0.0, 0.0, 0.0}, acc[4];
    solve_small(nc, M, rhs, y);
    double xu;
    if (nc == 1) {
        xu = solve(rhs[0], M[0][0], th[7], th[8]);
        acc[0] = xu;
    } else {
        solve_small(nc, M, eu, vv);
        xu = solve(y[0] / vv[0], 1.0 / vv[0], th[7], th[8]);
        double gx = xu * (th[7] * fabs(xu) + th[8] * xu * xu);
        for (int i = 0; i < nc; ++i) acc[i] = y[i] - vv[i] * gx;
        acc[0] = xu;
    }
    a[0] = v; a[1] = xu;
    a[2] = wd; a[3] = tis ? acc[iw] : 0.0;
    a[4] = zd; a[5] = lat ? acc[iz] : 0.0;
    a[6] = phd; a[7] = rol ? acc[ip] : 0.0;
    if (Fs_out) *Fs_out = -(E + D + cubic(th[6], th[7], th[8], xu)) + Fl;
}

/* out: 13 blocks of B*(n+1) doubles (u v udd w wd wdd z zd zdd phi phid phidd Fs). kin: 24 rows of 2n+1
 * (trunk kinematics, then those for the friction's normal force). geom: d[3], J[9] (pack axes, about the CoM).
 * Returns the number of diverged members. */
int packmj_chain_fx(int B, int n, const double *theta, const double *mass, const double *kin, double h,
                    const double *geom, const double *x0, const double *efx, int flags, double *out, int *diverged) {
    int nd = 0;
    long N1 = (long)n + 1, N2 = 2L * n + 1;
    for (int b = 0; b < B; ++b) {
        const double *th = theta + 9L * b, *e = efx + (long)PACKMJ_NEFX * b;
        double m = mass[b], x[8], k1[8], k2[8], k3[8], k4[8], y[8], Fs, K[12], KN[12];
        for (int i = 0; i < 8; ++i) x[i] = x0[8L * b + i];
        double *o[13];
        for (int k = 0; k < 13; ++k) o[k] = out + ((long)k * B + b) * N1;
        diverged[b] = 0;
        for (long i = 0; i <= n; ++i) {
#define KIN(j) for (int q = 0; q < 12; ++q) { K[q] = kin[q * N2 + (j)]; KN[q] = kin[(12 + q) * N2 + (j)]; }
            long j = 2 * i;
            KIN(j)
            accel_fx(th, m, geom, K, KN, e, flags, x, k1, &Fs);
            o[0][i] = x[0]; o[1][i] = x[1]; o[2][i] = k1[1]; o[3][i] = x[2]; o[4][i] = x[3]; o[5][i] = k1[3];
            o[6][i] = x[4]; o[7][i] = x[5]; o[8][i] = k1[5]; o[9][i] = x[6]; o[10][i] = x[7]; o[11][i] = k1[7];
            o[12][i] = Fs;
            if (i == n) break;
            KIN(j + 1)
            for (int q = 0; q < 8; ++q) y[q] = x[q] + 0.5 * h * k1[q];
            accel_fx(th, m, geom, K, KN, e, flags, y, k2, 0);
            for (int q = 0; q < 8; ++q) y[q] = x[q] + 0.5 * h * k2[q];
            accel_fx(th, m, geom, K, KN, e, flags, y, k3, 0);
            KIN(j + 2)
            for (int q = 0; q < 8; ++q) y[q] = x[q] + h * k3[q];
            accel_fx(th, m, geom, K, KN, e, flags, y, k4, 0);
#undef KIN
            for (int q = 0; q < 8; ++q) x[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]);
            if (!(fabs(x[0] + x[2]) <= U_LIMIT && fabs(x[4]) <= U_LIMIT && fabs(x[6]) <= 1.0)) {
                if (!diverged[b]) ++nd;
                diverged[b] = 1;
                for (int q = 0; q < 8; ++q) x[q] = 0.0;
            }
        }
    }
    return nd;
}
