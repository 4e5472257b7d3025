/* crazympc MCU: the real-time iteration around the generated stage functions (cmpc_mcu.h).
 *
 * The generated code (cmpc_stage.c, CasADi) defines for one problem, in cmpc_real:
 *   stage_qp(x, u, x_next, p, pi) -> A, B, b, H, g (and the empty path-constraint blocks)
 *   term_qp(x, x_ref)             -> HN, gN
 *   first_check(x, u)             -> the nonlinear successor F(x, u)
 * (crazympc.solvers.stage_functions; the Gauss-Newton stage_qp ignores its multiplier input pi),
 * and cmpc_problem.h/.c the dimensions, bounds and references; the RTI correction's Gauss-Newton step
 * is cmpc_project.h's (shared with the host's glue). This file keeps the plan (the nodes
 * X and inputs U the QP is linearised at), writes the stage-wise QP of cmpc_qp.h and calls the QP
 * solver: cmpc_qp_prepare in the preparation, cmpc_qp_solve in the feedback. No allocation.
 */
#include <string.h>

#include "mcu_rti.h"

#define CMPC_PROJECT_REAL cmpc_real
#if CMPC_FLOAT32
#define CMPC_PROJECT_SQRT sqrtf
#endif
#include "cmpc_project.h"

#ifdef CMPC_PROFILE /* the harness's clock and per-phase counters (mcu_harness.c) */
extern unsigned long cmpc_clock(void);
extern unsigned long cmpc_profile[];
#endif

#define CMPC_NXN ((CMPC_N + 1) * CMPC_NX)
#define CMPC_NUN (CMPC_N * CMPC_NU)

static struct {
  int initialised, have_plan, prepared, shift_pending, plan_age, ref_set;
  cmpc_real X[CMPC_NXN], U[CMPC_NUN];    /* the plan: the linearisation point */
  cmpc_real x_ref[CMPC_NX], P[CMPC_N * CMPC_NP];
  cmpc_real dX[CMPC_NXN], dU[CMPC_NUN];
  cmpc_real pi[CMPC_NX];                 /* zeros (stage_qp's unused multiplier input) */
  cmpc_real xf[CMPC_NX], cf[1];          /* first_check's outputs */
  cmpc_ocp_qp qp;
#if CMPC_H_CONST
  cmpc_real H_out[CMPC_NZ * CMPC_NZ]; /* stage_qp's H output, discarded: CMPC_H0 is every stage's */
#else
  cmpc_real H[CMPC_N][CMPC_NZ * CMPC_NZ];
#endif
  const cmpc_real *arg[CMPC_SZ_ARG + 1];
  cmpc_real *res[CMPC_SZ_RES + 1];
  int iw[CMPC_SZ_IW + 1];
  cmpc_real w[CMPC_SZ_W + 1];
  cmpc_mcu_info info;
} g;

int cmpc_mcu_init(void) {
  memset(&g, 0, sizeof(g));
  if (cmpc_qp_init() != 0) return -1;
  g.initialised = 1;
  return 0;
}

/* Stage parameters [x_ref_k, x_ref_k+1, u_ref] of every stage; marks the QP stale when they change. */
static void cmpc_set_reference(const cmpc_real *x_ref) {
  if (g.ref_set && memcmp(g.x_ref, x_ref, sizeof(g.x_ref)) == 0) return;
  memcpy(g.x_ref, x_ref, sizeof(g.x_ref));
  for (int k = 0; k < CMPC_N; ++k) {
    cmpc_real *p = g.P + k * CMPC_NP;
    memcpy(p, x_ref, sizeof(g.x_ref));
    memcpy(p + CMPC_NX, x_ref, sizeof(g.x_ref));
    for (int i = 0; i < CMPC_NU; ++i) p[2 * CMPC_NX + i] = CMPC_U_REF[i];
  }
  g.ref_set = 1;
  g.prepared = 0;
}

/* Linearise along the plan (stage_qp, term_qp) and prepare the QP. Returns 0, CMPC_MCU_NONFINITE when
 * a generated function fails, or CMPC_MCU_QP_FAILED when the QP solver cannot prepare the QP (the
 * condensed Hessian not positive definite in this precision). */
static int cmpc_linearise(void) {
  cmpc_ocp_qp *qp = &g.qp;
  g.prepared = 0;
#ifdef CMPC_PROFILE
  unsigned long t0 = cmpc_clock();
#endif
  for (int k = 0; k < CMPC_N; ++k) {
    const cmpc_real *x = g.X + k * CMPC_NX, *u = g.U + k * CMPC_NU;
    cmpc_qp_stage *st = &qp->stage[k];
    g.arg[0] = x; g.arg[1] = u; g.arg[2] = x + CMPC_NX; g.arg[3] = g.P + k * CMPC_NP; g.arg[4] = g.pi;
#if CMPC_H_CONST
    g.res[3] = g.H_out;
    st->H = CMPC_H0;
#else
    g.res[3] = g.H[k];
    st->H = g.H[k];
#endif
    g.res[0] = st->A; g.res[1] = st->B; g.res[2] = st->b; g.res[4] = st->g;
    g.res[5] = 0; g.res[6] = 0; g.res[7] = 0; /* the path-constraint blocks: empty */
    if (stage_qp(g.arg, g.res, g.iw, g.w, 0)) return CMPC_MCU_NONFINITE;
    for (int i = 0; i < CMPC_NU; ++i) {
      qp->lbu[k * CMPC_NU + i] = CMPC_UMIN[i] - u[i];
      qp->ubu[k * CMPC_NU + i] = CMPC_UMAX[i] - u[i];
    }
  }
  for (int k = 1; k <= CMPC_N; ++k) {
    const cmpc_real *x = g.X + k * CMPC_NX;
    for (int i = 0; i < CMPC_NBX; ++i) {
      qp->lbx[(k - 1) * CMPC_NBX + i] = CMPC_XMIN[i] - x[CMPC_IDXBX[i]];
      qp->ubx[(k - 1) * CMPC_NBX + i] = CMPC_XMAX[i] - x[CMPC_IDXBX[i]];
    }
  }
  g.arg[0] = g.X + CMPC_N * CMPC_NX; g.arg[1] = g.x_ref;
  g.res[0] = qp->HN; g.res[1] = qp->gN;
  if (term_qp(g.arg, g.res, g.iw, g.w, 0)) return CMPC_MCU_NONFINITE;
#ifdef CMPC_PROFILE
  cmpc_profile[0] += cmpc_clock() - t0;
#endif
  if (cmpc_qp_prepare(qp) != 0) return CMPC_MCU_QP_FAILED;
  g.prepared = 1;
  return 0;
}

/* Largest violation of the hard state bounds by the nonlinear successor F(x0, u0), 0 inside (NaN:
 * 1e30); leaves the successor in g.xf. */
static cmpc_real cmpc_first_violation(const cmpc_real *x0, const cmpc_real *u0) {
  g.arg[0] = x0; g.arg[1] = u0;
  g.res[0] = g.xf; g.res[1] = g.cf;
  if (first_check(g.arg, g.res, g.iw, g.w, 0)) return (cmpc_real)1e30;
  cmpc_real v = 0;
  for (int i = 0; i < CMPC_NBX; ++i) {
    cmpc_real x = g.xf[CMPC_IDXBX[i]], lo = CMPC_XMIN[i] - x, hi = x - CMPC_XMAX[i];
    if (!(lo <= v)) v = lo; /* also catches NaN */
    if (!(hi <= v)) v = hi;
  }
  return v;
}

/* The RTI correction (hard bounds; as crazympc/solvers/c/ocp_sqp.c): move u0 the least that brings
 * F(x0, u0) back inside the hard state bounds, Gauss-Newton steps with the first stage's B on the
 * components that left a bound (then held on it), saturated inputs held. The successor of the
 * corrected u0 is left in g.xf. */
static void cmpc_project_first(const cmpc_real *x0, cmpc_real *u0, cmpc_real v) {
  cmpc_real r[CMPC_NX], rows[CMPC_NX], frozen[CMPC_NU], du[CMPC_NU];
  for (int i = 0; i < CMPC_NX; ++i) rows[i] = 0;
  for (int i = 0; i < CMPC_NU; ++i) frozen[i] = 0;
  for (int it = 0; it < 4 && v > (cmpc_real)CMPC_RTI_CORRECTION; ++it) {
    for (int i = 0; i < CMPC_NX; ++i) r[i] = 0;
    for (int i = 0; i < CMPC_NBX; ++i) {
      int j = CMPC_IDXBX[i];
      cmpc_real x = g.xf[j], t = x < CMPC_XMIN[i] ? CMPC_XMIN[i] : (x > CMPC_XMAX[i] ? CMPC_XMAX[i] : x);
      if (t != x) rows[j] = 1;
      if (rows[j] != 0) r[j] = t - x;
    }
    if (cmpc_project_step(g.qp.stage[0].B, r, rows, frozen, du)) break;
    int any_free = 0;
    for (int i = 0; i < CMPC_NU; ++i) {
      cmpc_real ui = u0[i] + du[i];
      if (ui <= CMPC_UMIN[i]) { ui = CMPC_UMIN[i]; frozen[i] = 1; }
      if (ui >= CMPC_UMAX[i]) { ui = CMPC_UMAX[i]; frozen[i] = 1; }
      if (frozen[i] == 0) any_free = 1;
      u0[i] = ui;
    }
    v = cmpc_first_violation(x0, u0);
    if (!any_free) break;
  }
}

/* Solve the prepared QP for the state x and take the full step in place. Returns 1 when solved. */
static int cmpc_full_step(const cmpc_real *x) {
  cmpc_real dx0[CMPC_NX];
  cmpc_qp_info qi = {0, 0};
  for (int i = 0; i < CMPC_NX; ++i) dx0[i] = x[i] - g.X[i];
  int ok = cmpc_qp_solve(&g.qp, dx0, g.dX, g.dU, &qi);
  g.info.qp_status = qi.exitflag;
  g.info.qp_iterations = qi.iterations;
  if (!ok) return 0;
  if (!cmpc_finite(g.dX, CMPC_NXN) || !cmpc_finite(g.dU, CMPC_NUN)) {
    g.info.status = CMPC_MCU_NONFINITE;
    return 0;
  }
  for (int i = 0; i < CMPC_NXN; ++i) g.X[i] += g.dX[i];
  for (int i = 0; i < CMPC_NUN; ++i) g.U[i] += g.dU[i];
  return 1;
}

/* The first feedback without a plan starts the real-time iteration at hover: every node at the
 * measured state, every input the hover input. */
static void cmpc_cold_start(const cmpc_real *x) {
  for (int k = 0; k <= CMPC_N; ++k) memcpy(g.X + k * CMPC_NX, x, sizeof(cmpc_real) * CMPC_NX);
  for (int k = 0; k < CMPC_N; ++k) memcpy(g.U + k * CMPC_NU, CMPC_U_HOVER, sizeof(cmpc_real) * CMPC_NU);
  g.have_plan = 1;
  g.prepared = 0;
}

/* The input of a period whose QP was not applied: the previous plan's next input, or hover. */
static void cmpc_fallback(cmpc_real *u, int status) {
  g.info.status = status;
  g.plan_age += 1;
  g.info.plan_age = g.plan_age;
  if (g.have_plan && g.plan_age < CMPC_N) {
    memcpy(u, g.U, sizeof(cmpc_real) * CMPC_NU);
    g.info.source = CMPC_MCU_FROM_PLAN;
  } else {
    memcpy(u, CMPC_U_HOVER, sizeof(cmpc_real) * CMPC_NU);
    g.info.source = CMPC_MCU_FROM_HOVER;
  }
}

int cmpc_mcu_feedback_real(const cmpc_real x[CMPC_NX], const cmpc_real x_ref[CMPC_NX], cmpc_real u[CMPC_NU]) {
  memset(&g.info, 0, sizeof(g.info));
  g.info.plan_age = g.plan_age;
  if (!g.initialised) {
    memcpy(u, CMPC_U_HOVER, sizeof(cmpc_real) * CMPC_NU);
    g.info.status = CMPC_MCU_NOT_INITIALISED;
    g.info.source = CMPC_MCU_FROM_HOVER;
    return g.info.status;
  }
  g.shift_pending = g.have_plan; /* every period moves the plan on by one, solved or not */
  if (!cmpc_finite(x, CMPC_NX) || !cmpc_finite(x_ref, CMPC_NX)) {
    cmpc_fallback(u, CMPC_MCU_NONFINITE);
    return g.info.status;
  }
  cmpc_set_reference(x_ref);
  if (!g.have_plan) cmpc_cold_start(x);
  g.shift_pending = 1;
  int failed = g.prepared ? 0 : cmpc_linearise();
  if (failed) {
    cmpc_fallback(u, failed);
    return g.info.status;
  }
  if (!cmpc_full_step(x)) {
    cmpc_fallback(u, g.info.status == CMPC_MCU_NONFINITE ? CMPC_MCU_NONFINITE : CMPC_MCU_QP_FAILED);
    return g.info.status;
  }
  if (!CMPC_SOFT && CMPC_RTI_CORRECTION > 0) {
    cmpc_real v = cmpc_first_violation(x, g.U);
    if (v > (cmpc_real)CMPC_RTI_CORRECTION) {
      cmpc_project_first(x, g.U, v);
      memcpy(g.X + CMPC_NX, g.xf, sizeof(g.xf));
      g.info.corrected = 1;
    }
  }
  g.plan_age = 0;
  g.prepared = 0;
  memcpy(u, g.U, sizeof(cmpc_real) * CMPC_NU);
  g.info.status = CMPC_MCU_OK;
  g.info.source = CMPC_MCU_FROM_SOLUTION;
  return CMPC_MCU_OK;
}

int cmpc_mcu_prepare(void) {
  if (!g.initialised || !g.have_plan || !g.ref_set) return 0; /* nothing to prepare (yet) */
  if (g.shift_pending) {
    memmove(g.X, g.X + CMPC_NX, sizeof(cmpc_real) * CMPC_N * CMPC_NX);    /* X[N] stays */
    memmove(g.U, g.U + CMPC_NU, sizeof(cmpc_real) * (CMPC_N - 1) * CMPC_NU); /* U[N-1] stays */
    g.shift_pending = 0;
  }
  return cmpc_linearise();
}

int cmpc_mcu_set_plan_real(const cmpc_real *X, const cmpc_real *U) {
  if (!g.initialised) return CMPC_MCU_NOT_INITIALISED;
  if (!cmpc_finite(X, CMPC_NXN) || !cmpc_finite(U, CMPC_NUN)) return CMPC_MCU_NONFINITE;
  memcpy(g.X, X, sizeof(g.X));
  memcpy(g.U, U, sizeof(g.U));
  g.have_plan = 1;
  g.prepared = 0;
  g.shift_pending = 0;
  g.plan_age = 0;
  return 0;
}

int cmpc_mcu_feedback(const float x[CMPC_MCU_NX], const float x_ref[CMPC_MCU_NX], float u[CMPC_MCU_NU]) {
  cmpc_real xr[CMPC_NX], rr[CMPC_NX], ur[CMPC_NU];
  for (int i = 0; i < CMPC_NX; ++i) { xr[i] = x[i]; rr[i] = x_ref[i]; }
  int status = cmpc_mcu_feedback_real(xr, rr, ur);
  for (int i = 0; i < CMPC_NU; ++i) u[i] = (float)ur[i];
  return status;
}

int cmpc_mcu_step(const float x[CMPC_MCU_NX], const float x_ref[CMPC_MCU_NX], float u[CMPC_MCU_NU]) {
  int status = cmpc_mcu_feedback(x, x_ref, u);
  cmpc_mcu_prepare();
  return status;
}

int cmpc_mcu_set_plan(const float *X, const float *U) {
  static cmpc_real Xr[CMPC_NXN], Ur[CMPC_NUN];
  for (int i = 0; i < CMPC_NXN; ++i) Xr[i] = X[i];
  for (int i = 0; i < CMPC_NUN; ++i) Ur[i] = U[i];
  return cmpc_mcu_set_plan_real(Xr, Ur);
}

void cmpc_mcu_last_info(cmpc_mcu_info *info) { *info = g.info; }

void cmpc_mcu_plan_input(cmpc_real u[CMPC_NU]) { memcpy(u, g.U, sizeof(cmpc_real) * CMPC_NU); }
