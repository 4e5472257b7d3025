/* crazympc: the QP of cmpc_qp.h solved on its stage structure: a Riccati recursion for the
 * dynamics and a dual active-set method (Goldfarb and Idnani's) for the bounds.
 *
 * The QP without its bounds (cost and dynamics only) is solved by the Riccati recursion: the
 * preparation factorises it (P_N = HN; for k = N-1..0, Rbar_k = Huu + B'PB = L_k L_k',
 * K_k = -Rbar_k^-1 (Hux + B'PA), P_k = Hxx + A'PA + (Hux + B'PA)' K_k, and P_{k+1} b_k), and any
 * gradient is then one backward and one forward sweep (no factorisation): the solution map
 * z(q) = z0 + G q of a gradient perturbation q is affine, G negative semi-definite.
 *
 * A bound is a row a_i' z <= d_i with a_i = +-e_j (upper / lower side of one input or one bounded
 * state). With the working set W and its multipliers lam_W, z = z0 + G A_W' lam_W and the rows of
 * W hold with equality when M lam_W = A_W z0 - d_W, M = -A_W G A_W' (positive definite for
 * independent rows). The dual method keeps lam >= 0 and W's rows held, and adds the most violated
 * row p by raising its multiplier t from 0 while the others move as r = -M^-1 m (m = -A_W G a_p),
 * which lowers p's violation at the rate delta = a_p'(-G)a_p - m' M^-1 m, until p holds (p joins W)
 * or a multiplier of W reaches 0 first (that row leaves W, and p continues). The column G a_p is one
 * sweep (of the stages up to p's backward, all forward); M is kept as its Cholesky factor, grown by
 * a row when p joins W and re-triangularised by Givens rotations when a row leaves. No QP that the
 * bounds leave feasible stops before it is solved (the dual objective rises with every step and a
 * working set does not repeat; an iteration limit guards against rounding).
 *
 * Soft state bounds (CMPC_SOFT): a violation s >= 0 costs L1 s + L2 s^2, i.e. a row whose
 * multiplier reaches L1 gives way: a_i' z - d_i = s_i = (lam_i - L1) / (2 L2). Such a row is in W in
 * one of two modes: held (s = 0, 0 <= lam <= L1: a hard row) or slack (lam >= L1: M's diagonal
 * entry gains 1 / (2 L2) and d_i becomes d_i - L1 / (2 L2)). Multipliers crossing L1 switch the
 * mode (the row leaves W and joins it again in the other mode: z does not move).
 *
 * Every row's residual is computed again from z after each step: z is swept anew from the
 * multipliers (no accumulated drift). Static memory only, sized by the problem's constants.
 */
#include <math.h>
#include <string.h>

#include "cmpc_riccati.h"

#define CMPC_NVX (CMPC_N * CMPC_NBX)
#define CMPC_NROWS (2 * (CMPC_NVU + CMPC_NVX))
/* The working set's capacity: independent held rows are at most the N NU inputs' degrees of freedom
   (slack rows could come on top: a QP that needs more rows in W is reported unsolved, exit -5). Its
   factor is the largest array here: N NU (N NU + 1) / 2 reals. */
#ifndef CMPC_QP_WMAX
#define CMPC_QP_WMAX CMPC_NVU
#endif
#define CMPC_QP_LPACK (CMPC_QP_WMAX * (CMPC_QP_WMAX + 1) / 2)
#ifndef CMPC_QP_ABSENT /* a bound beyond this is no bound (the MCU's: generate.C_INFINITY = 1e30) */
#define CMPC_QP_ABSENT ((cmpc_real)1e29)
#endif
#ifndef CMPC_RQP_TOL /* a row counts as violated above this, in the problem's units: set by the build */
#error "CMPC_RQP_TOL: the violation tolerance (crazympc.mcu.generate, crazympc.solvers.riccati_qp)"
#endif
#ifndef CMPC_RQP_DEP /* p depends on W when delta <= CMPC_RQP_DEP a_p'(-G)a_p */
#define CMPC_RQP_DEP (CMPC_FLOAT32 ? 1e-5 : 1e-12)
#endif
#if CMPC_SOFT /* a slack row's extra diagonal in M, 1 / (2 L2) */
#define CMPC_SLACK_C ((cmpc_real)(0.5 / CMPC_SOFT_L2))
#else
#define CMPC_SLACK_C ((cmpc_real)0)
#endif
#ifndef CMPC_RQP_WARM /* start from the last working set, shifted (1), or from none (0) */
#define CMPC_RQP_WARM 1
#endif

/* A bound row: which variable (its index into z = [dX; dU]), side and bound. */
typedef struct {
  int var;         /* < (N+1) NX: dX[var]; else dU[var - (N+1) NX] */
  int stage;       /* the stage of the variable */
  cmpc_real sigma; /* +1 upper side, -1 lower side */
  cmpc_real bound; /* d_i = sigma * bound */
  int soft;
} cmpc_row;

/* One solver's state (the MCU's interface functions use one static instance; the host's glue one
   per handle). */
typedef struct {
  int prepared;
  cmpc_ric_t ric; /* the Riccati factorisation (cmpc_riccati.h) */
  /* Sweep work: the gradient (q = A_W' lam, and gN), one column G a. */
  cmpc_real q[CMPC_NZALL];
  cmpc_real col[CMPC_NZALL]; /* the pending row's (or a warm or switching row's) */
  /* The working set: rows, multipliers, modes, M's Cholesky factor (lower, packed by rows). */
  int W[CMPC_QP_WMAX], nW;
  short Wvar[CMPC_QP_WMAX], Wstage[CMPC_QP_WMAX]; /* W's rows' variables and stages */
  cmpc_real lam[CMPC_QP_WMAX];
  /* The last solution's working set and modes (the next QP's warm start, shifted by one stage). */
  int Wprev[CMPC_QP_WMAX], nWprev;
  unsigned char slackprev[CMPC_QP_WMAX];
  unsigned char slack[CMPC_QP_WMAX];
  unsigned char inW[CMPC_NROWS];
  cmpc_real Lw[CMPC_QP_LPACK];
  cmpc_real m[CMPC_QP_WMAX + 1], y[CMPC_QP_WMAX + 1], r[CMPC_QP_WMAX + 1];
} cmpc_rqp_t;

static int cmpc_off(int row) { return row * (row + 1) / 2; }

/* The variable and stage of every row (id = 2 q + side: q the input or bounded state, side 1 upper). */
static short cmpc_row_var[CMPC_NROWS / 2], cmpc_row_stage[CMPC_NROWS / 2];

static void cmpc_row_tables(void) {
  for (int q = 0; q < CMPC_NVU; ++q) {
    cmpc_row_stage[q] = (short)(q / CMPC_NU);
    cmpc_row_var[q] = (short)(CMPC_NZX + q);
  }
  for (int q = 0; q < CMPC_NVX; ++q) {
    int k = q / CMPC_NBX + 1;
    cmpc_row_stage[CMPC_NVU + q] = (short)k;
    cmpc_row_var[CMPC_NVU + q] = (short)(k * CMPC_NX + CMPC_IDXBX[q % CMPC_NBX]);
  }
}

static void cmpc_row_of(const cmpc_ocp_qp *qp, int id, cmpc_row *row) {
  int side = id & 1, q = id >> 1;
  row->sigma = side ? (cmpc_real)1 : (cmpc_real)-1;
  row->var = cmpc_row_var[q];
  row->stage = cmpc_row_stage[q];
  if (q < CMPC_NVU) {
    row->bound = side ? qp->ubu[q] : qp->lbu[q];
    row->soft = 0;
  } else {
    row->bound = side ? qp->ubx[q - CMPC_NVU] : qp->lbx[q - CMPC_NVU];
    row->soft = CMPC_SOFT;
  }
}

int cmpc_rqp_init(cmpc_rqp_t *w) {
  memset(w, 0, sizeof(*w));
  cmpc_row_tables();
  return 0;
}

int cmpc_rqp_prepare(cmpc_rqp_t *w, const cmpc_ocp_qp *qp) {
  CMPC_TIC(t0);
  w->prepared = cmpc_ric_factor(&w->ric, qp) == 0;
  CMPC_TOC(2, t0);
  return w->prepared ? 0 : -1;
}

static cmpc_real cmpc_zval(const cmpc_real *dX, const cmpc_real *dU, int var) {
  return var < CMPC_NZX ? dX[var] : dU[var - CMPC_NZX];
}

/* The gradient of the bounded QP at the multipliers: g's part comes from the stages; q = A_W' lam
 * (+ the pending row's). */
static void cmpc_gradient(cmpc_rqp_t *w, const cmpc_ocp_qp *qp, int pend, cmpc_real lamp) {
  memset(w->q, 0, sizeof(w->q));
  memcpy(w->q + CMPC_N * CMPC_NX, qp->gN, CMPC_NX * sizeof(cmpc_real));
  cmpc_row row;
  for (int i = 0; i < w->nW; ++i) w->q[w->Wvar[i]] += (w->W[i] & 1 ? w->lam[i] : -w->lam[i]);
  if (pend >= 0) {
    cmpc_row_of(qp, pend, &row);
    w->q[row.var] += row.sigma * lamp;
  }
}

/* The largest stage of W's rows; m_i = -a_Wi' c for the rows of W (c = G a), into w->m. */
static int cmpc_wmax_stage(cmpc_rqp_t *w) {
  int kmax = 0;
  for (int i = 0; i < w->nW; ++i)
    if (w->Wstage[i] > kmax) kmax = w->Wstage[i];
  return kmax;
}

static void cmpc_mvec(cmpc_rqp_t *w, const cmpc_real *c) {
  for (int i = 0; i < w->nW; ++i) w->m[i] = w->W[i] & 1 ? -c[w->Wvar[i]] : c[w->Wvar[i]];
}

/* y = Lw^-1 v (forward substitution); returns y'y. */
static cmpc_real cmpc_forward(cmpc_rqp_t *w, const cmpc_real *v) {
  cmpc_real yy = 0;
  for (int i = 0; i < w->nW; ++i) {
    const cmpc_real *Li = w->Lw + cmpc_off(i);
    cmpc_real a = v[i];
    for (int k = 0; k < i; ++k) a -= Li[k] * w->y[k];
    w->y[i] = a / Li[i];
    yy += w->y[i] * w->y[i];
  }
  return yy;
}

/* out = sign Lw'^-1 y (backward substitution). */
static void cmpc_backward(cmpc_rqp_t *w, cmpc_real sign, cmpc_real *out) {
  for (int i = w->nW - 1; i >= 0; --i) {
    cmpc_real a = sign * w->y[i];
    for (int k = i + 1; k < w->nW; ++k) a -= w->Lw[cmpc_off(k) + i] * out[k];
    out[i] = a / w->Lw[cmpc_off(i) + i];
  }
}

/* Append a row to W (its multiplier, mode, and factor row y with diagonal sqrt(delta)). */
static int cmpc_append(cmpc_rqp_t *w, const cmpc_row *row, int id, cmpc_real lam, int slack, cmpc_real delta) {
  int n = w->nW;
  if (n >= CMPC_QP_WMAX || !(delta > 0)) return -1;
  cmpc_real *Ln = w->Lw + cmpc_off(n);
  for (int k = 0; k < n; ++k) Ln[k] = w->y[k];
  Ln[n] = sqrt(delta);
  w->W[n] = id;
  w->Wvar[n] = (short)row->var;
  w->Wstage[n] = (short)row->stage;
  w->lam[n] = lam;
  w->slack[n] = (unsigned char)slack;
  w->inW[id] = 1;
  w->nW = n + 1;
  return 0;
}

/* Remove row j of W; the factor of M without it by Givens rotations on the rows below. */
static void cmpc_remove(cmpc_rqp_t *w, int j) {
  int n = w->nW;
  w->inW[w->W[j]] = 0;
  for (int t = j; t < n - 1; ++t) {
    /* Row t of the reduced factor is old row t + 1: rotate its columns t and t + 1. */
    cmpc_real *R = w->Lw + cmpc_off(t + 1);
    cmpc_real a = R[t], b = R[t + 1];
    cmpc_real h = sqrt(a * a + b * b);
    cmpc_real c = a / h, sn = b / h;
    for (int q = t + 1; q < n; ++q) {
      cmpc_real *Rq = w->Lw + cmpc_off(q);
      cmpc_real xa = Rq[t], xb = Rq[t + 1];
      Rq[t] = c * xa + sn * xb;
      Rq[t + 1] = -sn * xa + c * xb;
    }
  }
  /* Compact: new row t (t >= j) = old row t + 1's columns 0..t. */
  for (int t = j; t < n - 1; ++t) {
    const cmpc_real *src = w->Lw + cmpc_off(t + 1);
    cmpc_real *dst = w->Lw + cmpc_off(t);
    memmove(dst, src, (size_t)(t + 1) * sizeof(cmpc_real));
    w->W[t] = w->W[t + 1];
    w->Wvar[t] = w->Wvar[t + 1];
    w->Wstage[t] = w->Wstage[t + 1];
    w->lam[t] = w->lam[t + 1];
    w->slack[t] = w->slack[t + 1];
  }
  w->nW = n - 1;
}

/* delta of a row against W (its column c): a'(-G)a (+ the slack mode's 1 / (2 L2)) - m'M^-1 m,
 * leaving y and r for it. */
static cmpc_real cmpc_delta(cmpc_rqp_t *w, const cmpc_row *row, const cmpc_real *c, int slack, cmpc_real *mpp) {
  cmpc_mvec(w, c);
  cmpc_real yy = cmpc_forward(w, w->m);
  cmpc_backward(w, -1, w->r); /* r = -M^-1 m */
  *mpp = -row->sigma * c[row->var];
  return *mpp + (slack ? CMPC_SLACK_C : 0) - yy;
}

/* The range of row i's multiplier in its mode: a hard row [0, inf), a held soft row [0, L1], a
 * slack row [L1, inf) (the upper end inf: none). */
static void cmpc_range(const cmpc_rqp_t *w, int i, cmpc_real *lo, cmpc_real *hi) {
  const cmpc_real inf = (cmpc_real)1e38, l1 = (cmpc_real)CMPC_SOFT_L1;
  int soft = CMPC_SOFT && w->W[i] >= 2 * CMPC_NVU;
  *lo = soft && w->slack[i] ? l1 : 0;
  *hi = soft && !w->slack[i] ? l1 : inf;
}

/* The warm start: the last solution's working set shifted by one stage (the plan was shifted), its
 * rows taken in order as far as they are independent, their multipliers solved for (the rows held
 * at z0 = the unbounded solution in dX, dU), and rows whose multiplier is out of its range removed,
 * the worst first, until every one is in range (a dual feasible start); z swept from them. */
static void cmpc_warm(cmpc_rqp_t *w, const cmpc_ocp_qp *qp, const cmpc_real *dx0, cmpc_real *dX, cmpc_real *dU) {
  int ids[CMPC_QP_WMAX], n = 0, kmax = 0;
  unsigned char slk[CMPC_QP_WMAX];
  cmpc_row row;
  for (int i = 0; i < w->nWprev; ++i) {
    int id = w->Wprev[i], q = id >> 1, k = cmpc_row_stage[q];
    if (q < CMPC_NVU ? k == 0 : k == 1) continue; /* shifted out of the horizon (or onto x_0) */
    int nid = 2 * (q - (q < CMPC_NVU ? CMPC_NU : CMPC_NBX)) + (id & 1);
    cmpc_row_of(qp, nid, &row);
    if (!(fabs(row.bound) < CMPC_QP_ABSENT)) continue;
    ids[n] = nid;
    slk[n++] = w->slackprev[i];
    if (row.stage > kmax) kmax = row.stage;
  }
  for (int i = 0; i < n; ++i) {
    cmpc_row_of(qp, ids[i], &row);
    cmpc_ric_column(&w->ric, qp, row.var, row.stage, row.sigma, kmax, w->col);
    cmpc_real mpp, d = cmpc_delta(w, &row, w->col, slk[i], &mpp);
    if (d > (cmpc_real)CMPC_RQP_DEP * mpp) cmpc_append(w, &row, ids[i], 0, slk[i], d);
  }
  cmpc_real rhs[CMPC_QP_WMAX];
  for (int round = 0; w->nW > 0 && round <= CMPC_QP_WMAX; ++round) {
    for (int i = 0; i < w->nW; ++i) {
      cmpc_row_of(qp, w->W[i], &row);
      rhs[i] = row.sigma * (cmpc_zval(dX, dU, row.var) - row.bound) +
               (w->slack[i] ? (cmpc_real)CMPC_SOFT_L1 * CMPC_SLACK_C : 0);
    }
    cmpc_forward(w, rhs);
    cmpc_backward(w, 1, w->lam); /* lam = (M + D)^-1 rhs */
    int worst = -1;
    cmpc_real excess = 0;
    for (int i = 0; i < w->nW; ++i) {
      cmpc_real lo, hi;
      cmpc_range(w, i, &lo, &hi);
      cmpc_real e = lo - w->lam[i] > w->lam[i] - hi ? lo - w->lam[i] : w->lam[i] - hi;
      if (e > excess) {
        excess = e;
        worst = i;
      }
    }
    if (worst < 0) break;
    cmpc_remove(w, worst);
  }
  if (w->nW == 0) return; /* z is still the unbounded solution */
  cmpc_gradient(w, qp, -1, 0);
  cmpc_ric_sweep(&w->ric, qp, w->q, dx0, dX, dU);
}

int cmpc_rqp_solve(cmpc_rqp_t *w, const cmpc_ocp_qp *qp, const cmpc_real dx0[CMPC_NX], cmpc_real *dX, cmpc_real *dU,
                   cmpc_qp_info *info) {
  info->exitflag = 0;
  info->iterations = 0;
  if (!w->prepared) {
    info->exitflag = -1;
    return 0;
  }
  CMPC_TIC(t0);
  w->nW = 0;
  memset(w->inW, 0, sizeof(w->inW));
  int pend = -1, pslack = 0, it = 0;
  cmpc_real lamp = 0;
  cmpc_row prow;
  cmpc_gradient(w, qp, -1, 0);
  cmpc_ric_sweep(&w->ric, qp, w->q, dx0, dX, dU);
  if (CMPC_RQP_WARM && w->nWprev > 0) cmpc_warm(w, qp, dx0, dX, dU);
  w->nWprev = 0; /* until this solve succeeds: a failed one leaves no working set to start from */
  for (;;) {
    if (pend < 0) {
      /* The most violated row outside W. */
      cmpc_real worst = (cmpc_real)CMPC_RQP_TOL;
      cmpc_row row;
      for (int id = 0; id < CMPC_NROWS; ++id) {
        if (w->inW[id]) continue;
        cmpc_row_of(qp, id, &row);
        if (!(fabs(row.bound) < CMPC_QP_ABSENT)) continue;
        cmpc_real v = row.sigma * (cmpc_zval(dX, dU, row.var) - row.bound);
        if (!(v - v == 0)) {
          info->exitflag = -3; /* non-finite */
          return 0;
        }
        if (v > worst) {
          worst = v;
          pend = id;
        }
      }
      if (pend < 0) break; /* every row holds: solved */
      cmpc_row_of(qp, pend, &prow);
      lamp = 0;
      pslack = 0;
      int kmax = cmpc_wmax_stage(w);
      cmpc_ric_column(&w->ric, qp, prow.var, prow.stage, prow.sigma, kmax > prow.stage ? kmax : prow.stage, w->col);
    }
    if (++it > CMPC_QP_ITER_MAX) {
      info->exitflag = -2; /* iteration limit */
      info->iterations = it - 1;
      return 0;
    }
    cmpc_real mpp;
    cmpc_real delta = cmpc_delta(w, &prow, w->col, pslack, &mpp);
    cmpc_real rho = prow.sigma * (cmpc_zval(dX, dU, prow.var) - prow.bound);
    if (pslack) rho -= (lamp - (cmpc_real)CMPC_SOFT_L1) * CMPC_SLACK_C;
    const cmpc_real inf = (cmpc_real)1e38;
    cmpc_real t2 = delta > (cmpc_real)CMPC_RQP_DEP * mpp ? rho / delta : inf;
    if (t2 < 0) t2 = 0;
    cmpc_real t1 = inf;
    int blk = -1, kind = 0; /* kind 0: leaves W, 1: to slack, 2: to held */
    for (int i = 0; i < w->nW; ++i) { /* the first multiplier of W to reach an end of its range */
      cmpc_real ri = w->r[i], lo, hi, t = inf;
      cmpc_range(w, i, &lo, &hi);
      int kd = 0;
      if (ri < 0) {
        t = (w->lam[i] - lo) / -ri;
        kd = w->slack[i] ? 2 : 0;
      } else if (ri > 0 && hi < inf) {
        t = (hi - w->lam[i]) / ri;
        kd = 1;
      }
      if (t < 0) t = 0;
      if (t < t1) {
        t1 = t;
        blk = i;
        kind = kd;
      }
    }
    cmpc_real t3 = (prow.soft && !pslack) ? (cmpc_real)CMPC_SOFT_L1 - lamp : inf;
    if (t3 < 0) t3 = 0;
    cmpc_real t = t2 < t1 ? t2 : t1;
    if (t3 < t) t = t3;
    if (!(t < inf)) {
      info->exitflag = -4; /* infeasible: p depends on W and nothing can leave */
      info->iterations = it;
      return 0;
    }
    for (int i = 0; i < w->nW; ++i) w->lam[i] += t * w->r[i];
    lamp += t;
    if (t == t2 && t2 <= t1 && t2 <= t3) {
      /* p holds: it joins W (y is still its factor row). */
      if (cmpc_append(w, &prow, pend, lamp, pslack, delta) != 0) {
        info->exitflag = -5; /* the working set is full */
        info->iterations = it;
        return 0;
      }
      pend = -1;
    } else if (t == t3 && t3 <= t1) {
      pslack = 1;
    } else {
      int id = w->W[blk];
      int mode = w->slack[blk];
      cmpc_remove(w, blk);
      if (kind != 0) {
        /* The row switches mode: it joins W again in the other one (z does not move). */
        cmpc_row row;
        cmpc_row_of(qp, id, &row);
        int kmax = cmpc_wmax_stage(w);
        cmpc_ric_column(&w->ric, qp, row.var, row.stage, row.sigma, kmax > row.stage ? kmax : row.stage, w->col);
        cmpc_real mii;
        cmpc_real d = cmpc_delta(w, &row, w->col, !mode, &mii);
        if (cmpc_append(w, &row, id, (cmpc_real)CMPC_SOFT_L1, !mode, d) != 0) {
          info->exitflag = -5;
          info->iterations = it;
          return 0;
        }
        kmax = cmpc_wmax_stage(w); /* the pending row's column again (the buffer was the switching row's) */
        cmpc_ric_column(&w->ric, qp, prow.var, prow.stage, prow.sigma, kmax > prow.stage ? kmax : prow.stage, w->col);
      }
    }
    cmpc_gradient(w, qp, pend, lamp);
    cmpc_ric_sweep(&w->ric, qp, w->q, dx0, dX, dU);
  }
  info->exitflag = 1;
  info->iterations = it;
  memcpy(w->Wprev, w->W, (size_t)w->nW * sizeof(int));
  memcpy(w->slackprev, w->slack, (size_t)w->nW);
  w->nWprev = w->nW;
  CMPC_TOC(4, t0);
  return cmpc_finite(dX, CMPC_NZX) && cmpc_finite(dU, CMPC_NVU);
}

#ifndef CMPC_RQP_NO_INTERFACE /* the cmpc_qp.h interface on one static instance (the MCU's) */
static cmpc_rqp_t cmpc_rqp_static;

int cmpc_qp_init(void) { return cmpc_rqp_init(&cmpc_rqp_static); }

int cmpc_qp_prepare(const cmpc_ocp_qp *qp) { return cmpc_rqp_prepare(&cmpc_rqp_static, qp); }

int cmpc_qp_solve(const cmpc_ocp_qp *qp, const cmpc_real dx0[CMPC_NX], cmpc_real *dX, cmpc_real *dU,
                  cmpc_qp_info *info) {
  return cmpc_rqp_solve(&cmpc_rqp_static, qp, dx0, dX, dU, info);
}

void cmpc_qp_memory(unsigned long *arena_used, unsigned long *arena_size, unsigned long *late_calls) {
  *arena_used = 0;
  *arena_size = 0;
  *late_calls = 0;
}

unsigned long cmpc_qp_resolves(void) { return 0; }
#endif
