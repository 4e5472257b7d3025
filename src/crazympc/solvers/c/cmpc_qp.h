/* crazympc: the stage-wise QP of one real-time iteration and its solver's interface (one replaceable
 * file behind the MCU's RTI glue, mcu_rti.c; the Riccati QP also behind the host's, ocp_sqp.c).
 *
 * The glue fills the stage-wise QP of one real-time iteration, in deviations (dx, du) from the
 * linearisation point (the shifted plan), dx_0 given at feedback time:
 *
 *   min  sum_{k<N} 0.5 [dx_k; du_k]' H_k [dx_k; du_k] + g_k' [dx_k; du_k] + 0.5 dx_N' HN dx_N + gN' dx_N
 *   s.t. dx_{k+1} = A_k dx_k + B_k du_k + b_k                         (k < N)
 *        lbu_k <= du_k <= ubu_k                                        (k < N)
 *        lbx_k <= dx_k[CMPC_IDXBX] <= ubx_k                             (1 <= k <= N)
 *
 * the state bounds hard or, with CMPC_SOFT, soft: a violation s >= 0 of either side costs
 * CMPC_SOFT_L1 s + CMPC_SOFT_L2 s^2 (the NLP's slack penalty; HPIPM's Z = 2 L2, z = L1). Matrices are
 * dense and column-major as the CasADi-generated stage_qp writes them (H_k of (dx, du), NZ x NZ).
 * The solver may read them in the preparation and in the feedback (the glue keeps them unchanged
 * in between).
 *
 * A solver file implements the functions below (init, prepare: condense; solve: solve and
 * expand; and two counters for the harness); mcu_qp_daqp.c condenses the states out and solves the
 * dense QP in the inputs with DAQP. Another file with the same functions (e.g. a Riccati-based or
 * stage-wise active-set solver) replaces it without touching the glue.
 */
#ifndef CMPC_QP_H
#define CMPC_QP_H

#include "cmpc_problem.h"

#define CMPC_NZ (CMPC_NX + CMPC_NU)

/* 1 when every entry of v[0..n) is finite (NaN and inf give NaN in v - v). */
static inline int cmpc_finite(const cmpc_real *v, int n) {
  for (int i = 0; i < n; ++i)
    if (!(v[i] - v[i] == 0)) return 0;
  return 1;
}

/* One stage's linearisation, as stage_qp writes it (column-major). H is symmetric (the Gauss-Newton
 * Hessian) and points to the glue's storage: one per stage, or one constant matrix for every stage
 * when the cost's residuals are affine with a constant Jacobian (CMPC_H_CONST). */
typedef struct {
  cmpc_real A[CMPC_NX * CMPC_NX], B[CMPC_NX * CMPC_NU], b[CMPC_NX], g[CMPC_NZ];
  const cmpc_real *H; /* CMPC_NZ x CMPC_NZ */
} cmpc_qp_stage;

/* The stage-wise QP (the glue writes it in the preparation; dx_0 is passed to cmpc_qp_solve). */
typedef struct {
  cmpc_qp_stage stage[CMPC_N];
  cmpc_real HN[CMPC_NX * CMPC_NX], gN[CMPC_NX];
  cmpc_real lbu[CMPC_N * CMPC_NU], ubu[CMPC_N * CMPC_NU];     /* stage k at [k * CMPC_NU] */
  cmpc_real lbx[CMPC_N * CMPC_NBX], ubx[CMPC_N * CMPC_NBX];   /* stage k >= 1 at [(k - 1) * CMPC_NBX] */
} cmpc_ocp_qp;

/* What a solve did. */
typedef struct {
  int exitflag;   /* the solver's own code: > 0 solved, <= 0 not solved */
  int iterations; /* the solver's iterations */
} cmpc_qp_info;

/* Allocate the solver's workspace (once, at init). Returns 0, or -1 when it does not fit. */
int cmpc_qp_init(void);

/* Everything that does not depend on dx_0: called after the glue wrote qp (preparation).
 * Returns 0, or -1 on non-finite data. */
int cmpc_qp_prepare(const cmpc_ocp_qp *qp);

/* Everything that does (feedback): solve the prepared QP for dx_0 and expand the solution into
 * dX ((CMPC_N + 1) x CMPC_NX, dX[0] = dx0) and dU (CMPC_N x CMPC_NU). Returns 1 when solved, else 0
 * (dX, dU then undefined). */
int cmpc_qp_solve(const cmpc_ocp_qp *qp, const cmpc_real dx0[CMPC_NX], cmpc_real *dX, cmpc_real *dU,
                  cmpc_qp_info *info);

/* Memory: bytes of the solver's static arena used at init and its size, and allocations after init
 * (0 expected; a solver without an arena reports zeros). */
void cmpc_qp_memory(unsigned long *arena_used, unsigned long *arena_size, unsigned long *late_calls);

/* QPs solved again within a solve (solver-specific: DAQP's soft rows made soft afterwards). */
unsigned long cmpc_qp_resolves(void);

/* A solver's phases timed in cmpc_profile[] slots (the harness's clock, mcu_harness.c), with
 * CMPC_PROFILE: 1 condensing, 2 factorisation, 3 condensing dx_0, 4 solve (harness.PHASES). */
#ifdef CMPC_PROFILE
extern unsigned long cmpc_clock(void);
extern unsigned long cmpc_profile[];
#define CMPC_TIC(t) unsigned long t = cmpc_clock()
#define CMPC_TOC(slot, t) (cmpc_profile[slot] += cmpc_clock() - (t))
#else
#define CMPC_TIC(t)
#define CMPC_TOC(slot, t)
#endif

#endif
