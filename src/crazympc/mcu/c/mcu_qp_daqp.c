/* crazympc MCU: the QP of cmpc_qp.h condensed into a dense QP in the inputs and solved by DAQP.
 *
 * Condensing: dx_k = w_k + sum_{j<k} G_{k,j} du_j, with w the free response from dx_0
 * (w_0 = dx_0, w_{k+1} = A_k w_k + b_k) and G_{k+1,j} = A_k G_{k,j}, G_{j+1,j} = B_j. The dense QP
 *
 *   min 0.5 du' Hc du + fc' du   s.t.  lbu <= du <= ubu (simple bounds),  lbx - w <= Ac du <= ubx - w
 *
 * has one row of Ac per bounded state of nodes 1..N; with CMPC_SOFT they are DAQP's soft constraints
 * with the per-constraint linear weight w = L1 and reciprocal quadratic weight rho = 1 / (2 L2) in
 * the rows' own units, so that a violation s of a state bound costs L1 s + L2 s^2.
 *
 * Preparation (what does not depend on dx_0): Hc and Ac, column block by column block (one column
 * of G at a time; the backward recursion Y_k = Q_k G_{k,j} + A_k' Y_{k+1} gives
 * Hc_{k,j} = B_k' Y_{k+1} + S_k G_{k,j}), Hc's Cholesky factor, and DAQP's inverse factor and
 * M = Ac R^-1. Feedback: w, the adjoint
 * lam_k = Q_k w_k + q_k + A_k' lam_{k+1}, fc_j = r_j + S_j w_j + B_j' lam_{j+1}, the row bounds, the
 * solve, and the states expanded by the forward recursion.
 *
 * DAQP (its C sources from the PyPI sdist, compiled with this file; DAQP_SINGLE_PRECISION in float32
 * builds) allocates its workspace with malloc at setup: those calls are routed (-Dmalloc=...) to the
 * static arena below, CMPC_ARENA_BYTES, sized by a host run of the same build, and cmpc_qp_init is
 * the only caller. Every call after init is counted (cmpc_qp_memory), and none is expected.
 */
#include <string.h>

#include "api.h"
#include "constants.h"
#include "utils.h"
#include <math.h>

#include "cmpc_qp.h"

#define CMPC_NV (CMPC_N * CMPC_NU)
#define CMPC_NR (CMPC_N * CMPC_NBX)
#define CMPC_NC (CMPC_NV + CMPC_NR)
#define CMPC_NXU (CMPC_NX * CMPC_NU)

#ifndef CMPC_ARENA_BYTES
#define CMPC_ARENA_BYTES (1 << 22)
#endif

typedef char cmpc_same_precision[sizeof(c_float) == sizeof(cmpc_real) ? 1 : -1];

/* ---- The static arena DAQP's allocations go to. ---- */
static unsigned char cmpc_arena[CMPC_ARENA_BYTES] __attribute__((aligned(8)));
static unsigned long cmpc_arena_used, cmpc_arena_late;
static int cmpc_arena_locked, cmpc_arena_full;

void *cmpc_arena_malloc(size_t n) {
  unsigned long need = 8 + ((n + 7) & ~(size_t)7); /* an 8-byte header holds the size (realloc) */
  if (cmpc_arena_locked) cmpc_arena_late += 1;
  if (cmpc_arena_used + need > CMPC_ARENA_BYTES) {
    cmpc_arena_full = 1;
    return NULL;
  }
  unsigned char *p = cmpc_arena + cmpc_arena_used;
  *(unsigned long *)p = (unsigned long)n;
  cmpc_arena_used += need;
  return p + 8;
}

void *cmpc_arena_calloc(size_t count, size_t size) {
  void *p = cmpc_arena_malloc(count * size);
  if (p) memset(p, 0, count * size);
  return p;
}

void *cmpc_arena_realloc(void *old, size_t n) {
  void *p = cmpc_arena_malloc(n);
  if (p && old) {
    unsigned long had = *(unsigned long *)((unsigned char *)old - 8);
    memcpy(p, old, had < n ? had : n);
  }
  return p;
}

void cmpc_arena_free(void *p) { (void)p; /* the arena is never released */ }

/* ---- The dense QP and DAQP's problem, settings and workspace. ---- */
/* Hp: the condensed Hessian's upper triangle packed row by row (row i holds columns i..n-1), then
   in place its Cholesky factor R (Hc = R' R), which DAQP takes as a factored Hessian
   (problem_type 2): DAQP would otherwise regularise a Hessian this ill-conditioned in float32
   (cond ~1e6 here; its test is n eps cond > 0.1) and take proximal iterations, which cycle. */
#define CMPC_NP_PACKED (CMPC_NV * (CMPC_NV + 1) / 2)
static c_float Hp[CMPC_NP_PACKED], fc[CMPC_NV], Ac[CMPC_NR * CMPC_NV], bu[CMPC_NC], bl[CMPC_NC], xs[CMPC_NV];
static int sense[CMPC_NC];
/* Soft state bounds: DAQP sizes its working set for n plus the number of soft constraints (its
   LDL factor grows as (n + ns)^2 / 2), so at most CMPC_NS_CAP rows are soft in one QP: the rows
   nearest to or beyond their bounds at the free response. A hard row that the solution holds with a
   multiplier above L1 would carry a slack in the soft QP: it is made soft and the QP solved again.
   The result is the soft QP's solution whenever no more than CMPC_NS_CAP rows need a slack, else the
   QP is reported unsolved. */
#define CMPC_NS_CAP (CMPC_SOFT ? (CMPC_NR < CMPC_NV ? CMPC_NR : CMPC_NV) : 0)
#define CMPC_SOFT_ROUNDS 4
static c_float lam[CMPC_NC], margin[CMPC_NR];
static int cmpc_resolves;
static cmpc_real Gc[(CMPC_N + 1) * CMPC_NXU], Yb[2][CMPC_NXU];
static cmpc_real wf[(CMPC_N + 1) * CMPC_NX], adj[(CMPC_N + 1) * CMPC_NX];
static DAQPProblem prob;
static DAQPSettings settings;
static DAQPWorkspace work;
static int cmpc_factor_flag;

/* Where (r, c), c >= r, sits in Hp. */
static int cmpc_packed(int r, int c) { return r * CMPC_NV - r * (r - 1) / 2 + (c - r); }

int cmpc_qp_init(void) {
  daqp_default_settings(&settings);
  settings.eq_reduction = DAQP_EQ_REDUCTION_OFF;
  settings.iter_limit = CMPC_QP_ITER_MAX;
  settings.primal_tol = (c_float)CMPC_QP_PRIMAL_TOL;
#if CMPC_FLOAT32
  settings.sing_tol = (c_float)1e-7; /* DAQP's default 3.7e-11 is below float32's rounding */
#endif
  /* A well-posed placeholder QP of the right size (R = I): setup allocates the workspace for it. */
  for (int i = 0; i < CMPC_NV; ++i) Hp[cmpc_packed(i, i)] = 1;
  for (int r = 0; r < CMPC_NR; ++r) Ac[r * CMPC_NV + r % CMPC_NV] = 1;
  for (int i = 0; i < CMPC_NC; ++i) { bu[i] = 1; bl[i] = -1; sense[i] = 0; }
  for (int r = 0; r < CMPC_NS_CAP; ++r) sense[CMPC_NV + r] = DAQP_SOFT; /* sizes the working set */
  prob.n = CMPC_NV; prob.m = CMPC_NC; prob.ms = CMPC_NV;
  prob.H = Hp; prob.f = fc; prob.A = Ac; prob.bupper = bu; prob.blower = bl; prob.sense = sense;
  prob.break_points = NULL; prob.nh = 0; prob.problem_type = 2;
  work.settings = &settings;
  int flag = setup_daqp(&prob, &work, NULL);
  if (flag >= 0 && CMPC_SOFT) {
    /* The penalties per constraint, in the units of the rows (DAQP scales them with each row's
       normalisation; its uniform settings->w_soft, rho_soft are in the normalised rows' units). */
    c_float *rho = bu, *w = bl; /* (the bounds' buffers, borrowed: DAQP copies the weights) */
    for (int i = 0; i < CMPC_NC; ++i) {
      rho[i] = i < CMPC_NV ? 0 : (c_float)(1.0 / (2.0 * CMPC_SOFT_L2));
      w[i] = i < CMPC_NV ? 0 : (c_float)CMPC_SOFT_L1;
    }
    if (!daqp_set_soft_weights(&work, rho, rho, w, w)) flag = -1;
    for (int i = 0; i < CMPC_NC; ++i) { bu[i] = 1; bl[i] = -1; }
  }
  cmpc_arena_locked = 1;
  memset(Ac, 0, sizeof(Ac)); /* the condensed rows only ever fill the blocks below the diagonal */
  return (flag < 0 || cmpc_arena_full) ? -1 : 0;
}

void cmpc_qp_memory(unsigned long *arena_used, unsigned long *arena_size, unsigned long *late_calls) {
  *arena_used = cmpc_arena_used;
  *arena_size = CMPC_ARENA_BYTES;
  *late_calls = cmpc_arena_late;
}

static cmpc_real cmpc_dot(const cmpc_real *a, const cmpc_real *b, int n) {
  cmpc_real s = 0;
  for (int i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}

/* Row i of Q_k (H's top-left block) times the vector v, and row a of S_k (S points to it) times v:
   with a diagonal constant Hessian (CMPC_H_DIAG) one product, and none. */
#if CMPC_H_DIAG
#define CMPC_QG(H, i, v) ((H)[(i) + CMPC_NZ * (i)] * (v)[i])
#define CMPC_SG(S, v) ((cmpc_real)0)
#else
#define CMPC_QG(H, i, v) cmpc_dot((H) + CMPC_NZ * (i), (v), CMPC_NX)
#define CMPC_SG(S, v) cmpc_dot((S), (v), CMPC_NX)
#endif

/* C = A B (A: CMPC_NX x CMPC_NX, B and C: CMPC_NX x CMPC_NU, column-major). */
static void cmpc_gemm_ab(const cmpc_real *A, const cmpc_real *B, cmpc_real *C) {
  for (int j = 0; j < CMPC_NU; ++j) {
    cmpc_real *cj = C + CMPC_NX * j;
    for (int i = 0; i < CMPC_NX; ++i) cj[i] = 0;
    for (int l = 0; l < CMPC_NX; ++l) {
      const cmpc_real blj = B[l + CMPC_NX * j], *al = A + CMPC_NX * l;
      for (int i = 0; i < CMPC_NX; ++i) cj[i] += al[i] * blj;
    }
  }
}

/* Column block j of the condensed Hessian (into Hp's upper triangle) and of Ac. H_k is symmetric,
   so its rows are read as its (contiguous) columns. */
static void cmpc_condense_column(const cmpc_ocp_qp *qp, int j) {
  memcpy(Gc + (j + 1) * CMPC_NXU, qp->stage[j].B, sizeof(cmpc_real) * CMPC_NXU);
  for (int k = j + 1; k < CMPC_N; ++k) cmpc_gemm_ab(qp->stage[k].A, Gc + k * CMPC_NXU, Gc + (k + 1) * CMPC_NXU);
  for (int k = j + 1; k <= CMPC_N; ++k) {
    const cmpc_real *G = Gc + k * CMPC_NXU;
    for (int i = 0; i < CMPC_NBX; ++i) {
      c_float *row = Ac + ((k - 1) * CMPC_NBX + i) * CMPC_NV + j * CMPC_NU;
      for (int c = 0; c < CMPC_NU; ++c) row[c] = G[CMPC_IDXBX[i] + CMPC_NX * c];
    }
  }
  cmpc_real *Y = Yb[0], *T = Yb[1];
  cmpc_gemm_ab(qp->HN, Gc + CMPC_N * CMPC_NXU, Y); /* Y_N = HN G_N */
  for (int k = CMPC_N - 1; k >= j; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *G = Gc + k * CMPC_NXU, *H = st->H;
    for (int a = 0; a < CMPC_NU; ++a) {
      const cmpc_real *Ba = st->B + CMPC_NX * a, *Sa = H + CMPC_NZ * (CMPC_NX + a); /* S_k row a */
      for (int c = k > j ? 0 : a; c < CMPC_NU; ++c) {
        cmpc_real s = cmpc_dot(Ba, Y + CMPC_NX * c, CMPC_NX);
        if (k > j) /* Hc(k, j)[a][c] = B_k' Y_k+1 + S_k G_kj, stored as its transpose (upper) */
          Hp[cmpc_packed(j * CMPC_NU + c, k * CMPC_NU + a)] = s + CMPC_SG(Sa, G + CMPC_NX * c);
        else /* Hc(j, j)[a][c] = B_j' Y_j+1 + R_j, c >= a */
          Hp[cmpc_packed(j * CMPC_NU + a, j * CMPC_NU + c)] = s + Sa[CMPC_NX + c];
      }
    }
    if (k == j) break;
    for (int c = 0; c < CMPC_NU; ++c)
      for (int i = 0; i < CMPC_NX; ++i) /* Y_k = Q_k G_kj + A_k' Y_k+1 */
        T[i + CMPC_NX * c] = CMPC_QG(H, i, G + CMPC_NX * c) + cmpc_dot(st->A + CMPC_NX * i, Y + CMPC_NX * c, CMPC_NX);
    cmpc_real *swap = Y;
    Y = T;
    T = swap;
  }
}

/* Hp := its Cholesky factor R, in place (packed rows). Returns 0, or -1 when not positive definite. */
static int cmpc_cholesky(void) {
  for (int i = 0, di = 0; i < CMPC_NV; di += CMPC_NV - i, ++i) {
    for (int j = i; j < CMPC_NV; ++j) {
      c_float s = Hp[di + j - i];
      for (int k = 0, dk = 0; k < i; dk += CMPC_NV - k, ++k) s -= Hp[dk + i - k] * Hp[dk + j - k];
      if (j > i) {
        Hp[di + j - i] = s / Hp[di];
      } else {
        if (!(s > 0)) return -1; /* also NaN */
        Hp[di] = sqrt(s);
      }
    }
  }
  return 0;
}

int cmpc_qp_prepare(const cmpc_ocp_qp *qp) {
  CMPC_TIC(t0);
  for (int j = 0; j < CMPC_N; ++j) cmpc_condense_column(qp, j);
  CMPC_TOC(1, t0);
  CMPC_TIC(t1);
  /* Factorise, and form M = Ac R^-1 now (the bounds and the gradient follow in the feedback). */
  cmpc_factor_flag = cmpc_cholesky();
  if (cmpc_factor_flag == 0)
    cmpc_factor_flag = daqp_update_ldp(DAQP_UPDATE_Rinv | DAQP_UPDATE_M, &work, &prob);
  CMPC_TOC(2, t1);
  return cmpc_factor_flag == -1 ? -1 : 0;
}

/* The free response w, the adjoint lam, the condensed gradient and the bounds for dx_0. */
static void cmpc_condense_dx0(const cmpc_ocp_qp *qp, const cmpc_real *dx0) {
  memcpy(wf, dx0, sizeof(cmpc_real) * CMPC_NX);
  for (int k = 0; k < CMPC_N; ++k) { /* w_k+1 = A_k w_k + b_k */
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *w = wf + k * CMPC_NX;
    cmpc_real *wn = wf + (k + 1) * CMPC_NX;
    memcpy(wn, st->b, sizeof(cmpc_real) * CMPC_NX);
    for (int l = 0; l < CMPC_NX; ++l)
      for (int i = 0; i < CMPC_NX; ++i) wn[i] += st->A[i + CMPC_NX * l] * w[l];
  }
  cmpc_real *lam = adj + CMPC_N * CMPC_NX;
  const cmpc_real *wN = wf + CMPC_N * CMPC_NX;
  for (int i = 0; i < CMPC_NX; ++i) lam[i] = qp->gN[i] + cmpc_dot(qp->HN + CMPC_NX * i, wN, CMPC_NX);
  for (int k = CMPC_N - 1; k >= 0; --k) {
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *w = wf + k * CMPC_NX, *ln = adj + (k + 1) * CMPC_NX, *H = st->H;
    for (int a = 0; a < CMPC_NU; ++a) /* fc_k = r_k + S_k w_k + B_k' lam_k+1 */
      fc[k * CMPC_NU + a] = st->g[CMPC_NX + a] + CMPC_SG(H + CMPC_NZ * (CMPC_NX + a), w) +
                            cmpc_dot(st->B + CMPC_NX * a, ln, CMPC_NX);
    if (k == 0) break;
    cmpc_real *l = adj + k * CMPC_NX;
    for (int i = 0; i < CMPC_NX; ++i) /* lam_k = q_k + Q_k w_k + A_k' lam_k+1 */
      l[i] = st->g[i] + CMPC_QG(H, i, w) + cmpc_dot(st->A + CMPC_NX * i, ln, CMPC_NX);
  }
  for (int i = 0; i < CMPC_NV; ++i) { bl[i] = qp->lbu[i]; bu[i] = qp->ubu[i]; }
  for (int k = 1; k <= CMPC_N; ++k)
    for (int i = 0; i < CMPC_NBX; ++i) {
      int r = (k - 1) * CMPC_NBX + i;
      cmpc_real x = wf[k * CMPC_NX + CMPC_IDXBX[i]];
      bl[CMPC_NV + r] = qp->lbx[r] - x;
      bu[CMPC_NV + r] = qp->ubx[r] - x;
      margin[r] = bu[CMPC_NV + r] < -bl[CMPC_NV + r] ? bu[CMPC_NV + r] : -bl[CMPC_NV + r];
    }
}

/* Mark the CMPC_NS_CAP rows of smallest margin (nearest to, or beyond, a bound at the free response)
   soft, the others hard; every QP starts from an empty working set (the previous solution's active
   set shifted by one stage took more DAQP iterations than none on the recorded sequences). */
static void cmpc_choose_soft(void) {
  for (int i = 0; i < CMPC_NC; ++i) sense[i] = 0;
  if (CMPC_NS_CAP == CMPC_NR) {
    for (int r = 0; r < CMPC_NR; ++r) sense[CMPC_NV + r] = DAQP_SOFT;
    return;
  }
  for (int n = 0; n < CMPC_NS_CAP; ++n) {
    int best = -1;
    for (int r = 0; r < CMPC_NR; ++r)
      if (!sense[CMPC_NV + r] && (best < 0 || margin[r] < margin[best])) best = r;
    sense[CMPC_NV + best] = DAQP_SOFT;
  }
}

/* After a solve: make soft every hard row the solution holds with a multiplier above L1 (in the
   row's units: DAQP's multipliers are those of its normalised rows). Returns how many, or -1 when
   they do not fit under CMPC_NS_CAP. */
static int cmpc_harden_check(void) {
  int soft = 0, added = 0;
  for (int r = 0; r < CMPC_NR; ++r) soft += sense[CMPC_NV + r] != 0;
  for (int i = 0; i < work.n_active; ++i) {
    int id = work.WS[i];
    if (id < CMPC_NV || (sense[id] & DAQP_SOFT)) continue;
    c_float l = lam[id] < 0 ? -lam[id] : lam[id];
    if (l * work.scaling[id] > (c_float)CMPC_SOFT_L1) {
      if (soft + added >= CMPC_NS_CAP) return -1;
      sense[id] = DAQP_SOFT;
      added += 1;
    }
  }
  return added;
}

int cmpc_qp_solve(const cmpc_ocp_qp *qp, const cmpc_real dx0[CMPC_NX], cmpc_real *dX, cmpc_real *dU, cmpc_qp_info *info) {
  info->exitflag = 0;
  info->iterations = 0;
  if (cmpc_factor_flag < 0) {
    info->exitflag = cmpc_factor_flag;
    return 0;
  }
  CMPC_TIC(t0);
  cmpc_condense_dx0(qp, dx0);
  CMPC_TOC(3, t0);
  CMPC_TIC(t1);
  cmpc_choose_soft();
  int flag = 0, iterations = 0;
  for (int round = 0; round < CMPC_SOFT_ROUNDS; ++round) {
    flag = daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d | DAQP_UPDATE_sense, &work, &prob);
    DAQPResult res;
    memset(&res, 0, sizeof(res));
    res.x = xs;
    res.lam = lam;
    if (flag >= 0) {
      daqp_solve(&res, &work);
      flag = res.exitflag;
    }
    iterations += work.iterations;
    if (!CMPC_SOFT || CMPC_NS_CAP == CMPC_NR || (flag != DAQP_EXIT_OPTIMAL && flag != DAQP_EXIT_SOFT_OPTIMAL)) break;
    int added = cmpc_harden_check();
    if (added < 0) flag = 0; /* more rows need a slack than the cap: not solved */
    if (added <= 0) break;
    cmpc_resolves += 1;
  }
  info->exitflag = flag;
  info->iterations = iterations;
  CMPC_TOC(4, t1);
  if (flag != DAQP_EXIT_OPTIMAL && flag != DAQP_EXIT_SOFT_OPTIMAL) return 0;
  memcpy(dU, xs, sizeof(cmpc_real) * CMPC_NV);
  memcpy(dX, dx0, sizeof(cmpc_real) * CMPC_NX);
  for (int k = 0; k < CMPC_N; ++k) { /* dx_k+1 = A_k dx_k + B_k du_k + b_k */
    const cmpc_qp_stage *st = &qp->stage[k];
    const cmpc_real *x = dX + k * CMPC_NX, *u = dU + k * CMPC_NU;
    cmpc_real *xn = dX + (k + 1) * CMPC_NX;
    memcpy(xn, st->b, sizeof(cmpc_real) * CMPC_NX);
    for (int l = 0; l < CMPC_NX; ++l)
      for (int i = 0; i < CMPC_NX; ++i) xn[i] += st->A[i + CMPC_NX * l] * x[l];
    for (int c = 0; c < CMPC_NU; ++c)
      for (int i = 0; i < CMPC_NX; ++i) xn[i] += st->B[i + CMPC_NX * c] * u[c];
  }
  return 1;
}

unsigned long cmpc_qp_resolves(void) { return (unsigned long)cmpc_resolves; }
