/* packmj compiled drive: computed-torque trunk drive + cubic pack suspension as mjcb_control, and the RK4
 * stepping loop. Compiled on first use against the headers of the installed mujoco wheel and loaded with ctypes
 * (packmj/native.py); packmj/engine.py holds the same algorithm in Python as the fallback and the reference.
 *
 * Control callback, at every RK4 stage (mj_forward has computed qM, qfrc_bias, qfrc_passive):
 *   trunk qacc  = prescribed qacc_ref at d->time (reference tabulated on the half-step grid)
 *   pack row    : M_pp x + c2 sgn(x) x^2 + c3 x^3 = -F_pe(u) - F_pd(u_dot) - h_p - M_pt qacc_t   (x = u_ddot)
 *   qfrc_applied[pack]  = -(F_pe + F_pd + c2 sgn(x) x^2 + c3 x^3)   (c1 x is in M_pp: joint armature)
 *   qfrc_applied[trunk] = M_tt qacc_t + M_tp x + h_t              (h = qfrc_bias - qfrc_passive)
 * so that MuJoCo's own forward dynamics returns qacc = [qacc_t, x] exactly.
 */
#include <math.h>
#include <string.h>
#include <mujoco/mujoco.h>
#include "suspension.h"

#define PACKMJ_NATIVE_ABI 2

typedef struct {
  double h;               /* reference grid spacing (half the RK4 step), s; row k is at time k h */
  int nref;               /* rows of qacc_ref */
  int trunk_dof;          /* first dof of the trunk free joint */
  int pack_qpos;          /* qpos address of the slide */
  int pack_dof;           /* dof address of the slide */
  const double* qacc_ref; /* (nref, 6): world linear acc of the trunk CoM, angular acc in trunk axes */
  double a[3], b[3], c[3];
  double* M;              /* nv*nv scratch */
  int status;             /* 0 ok, 1 callback time off the reference grid */
  double u_ddot;          /* x of the last evaluation */
} packmj_ctx;

static packmj_ctx* g_ctx = 0;
static mjfGeneric g_prev = 0;
static int g_installed = 0;

int packmj_abi(void) { return PACKMJ_NATIVE_ABI; }
int packmj_ctx_size(void) { return (int)sizeof(packmj_ctx); }

static double signed_cubic(const double* p, double x) { return packmj_signed_cubic(p[0], p[1], p[2], x); }
#define solve_udd packmj_solve_cubic

static void packmj_control(const mjModel* m, mjData* d) {
  packmj_ctx* c = g_ctx;
  if (!c) return;
  int nv = m->nv, p = c->pack_dof, t = c->trunk_dof;
  double kf = d->time / c->h;
  long k = lround(kf);
  if (k < 0 || k >= c->nref || fabs(kf - (double)k) > 1e-6) {
    c->status = 1;
    k = k < 0 ? 0 : (k >= c->nref ? c->nref - 1 : k);
  }
  const double* qa = c->qacc_ref + 6 * k;
  double* M = c->M;
  mj_fullM(m, d, M);
  double u = d->qpos[c->pack_qpos], ud = d->qvel[p];
  double Fe = signed_cubic(c->a, u), Fd = signed_cubic(c->b, ud);
  double R = -Fe - Fd - (d->qfrc_bias[p] - d->qfrc_passive[p]);
  for (int j = 0; j < 6; j++) R -= M[p * nv + t + j] * qa[j];
  double x = solve_udd(R, M[p * nv + p], c->c[1], c->c[2]);
  mju_zero(d->qfrc_applied, nv);
  d->qfrc_applied[p] = -(Fe + Fd + x * (c->c[1] * fabs(x) + c->c[2] * x * x));
  for (int i = t; i < t + 6; i++) {
    double f = d->qfrc_bias[i] - d->qfrc_passive[i] + M[i * nv + p] * x;
    for (int j = 0; j < 6; j++) f += M[i * nv + t + j] * qa[j];
    d->qfrc_applied[i] = f;
  }
  c->u_ddot = x;
}

/* Make ctx the active drive and install the control callback (remembering the previous one). */
void packmj_install(packmj_ctx* ctx) {
  if (!g_installed) {
    g_prev = mjcb_control;
    g_installed = 1;
  }
  g_ctx = ctx;
  mjcb_control = packmj_control;
}

void packmj_uninstall(void) {
  if (g_installed) mjcb_control = g_prev;
  g_installed = 0;
  g_prev = 0;
  g_ctx = 0;
}

/* Step nstep RK4 steps from the current state. After each step the integrated trunk state is compared with
 * the next reference row (qpos_ref, (nstep+1) x 7): track[0] max position error (m), track[1] max rotation error (rad).
 * Every rec_every steps (u, u_dot) is appended to rec (rec[0:2] = initial state).
 * Returns 0, -1 if the callback saw a time off the reference grid, or i+1 if |u| > u_limit after step i. */
int packmj_run(const mjModel* m, mjData* d, packmj_ctx* ctx, int nstep, int rec_every, const double* qpos_ref,
               int trunk_qpos, double u_limit, double* rec, double* track) {
  int pq = ctx->pack_qpos, pd = ctx->pack_dof, r = 1;
  rec[0] = d->qpos[pq];
  rec[1] = d->qvel[pd];
  track[0] = track[1] = 0.0;
  for (int i = 0; i < nstep; i++) {
    d->time = (double)i * 2.0 * ctx->h; /* no accumulated rounding in the clock */
    mj_step(m, d);
    if (ctx->status) return -1;
    const double* qr = qpos_ref + 7 * (i + 1);
    const double* q = d->qpos + trunk_qpos;
    double ep = sqrt((q[0] - qr[0]) * (q[0] - qr[0]) + (q[1] - qr[1]) * (q[1] - qr[1]) +
                     (q[2] - qr[2]) * (q[2] - qr[2]));
    double qc[4] = {qr[3], -qr[4], -qr[5], -qr[6]}, qe[4];
    mju_mulQuat(qe, qc, q + 3);
    double er = 2.0 * sqrt(qe[1] * qe[1] + qe[2] * qe[2] + qe[3] * qe[3]);
    if (ep > track[0]) track[0] = ep;
    if (er > track[1]) track[1] = er;
    double u = d->qpos[pq];
    if (!(fabs(u) <= u_limit)) return i + 1;
    if ((i + 1) % rec_every == 0) {
      rec[2 * r] = u;
      rec[2 * r + 1] = d->qvel[pd];
      r++;
    }
  }
  return 0;
}
