/* crazympc: the Riccati recursion of the stage-wise QP of cmpc_qp.h without its bounds (cost and
 * dynamics only), the part of cmpc_qp_riccati.c that works on the stages.
 *
 * cmpc_ric_factor factorises it (P_N = HN; for k = N-1..0, Rbar_k = Huu + B'PB = L_k L_k',
 * K_k = -Rbar_k^-1 (Hux + B'PA), P_k = Hxx + A'PA + (Hux + B'PA)' K_k, and P_{k+1} b_k); then any
 * gradient is one backward and one forward sweep (cmpc_ric_sweep), and G a, the solution's response
 * to a unit gradient on one variable, a sweep without b and dx0 from that variable's stage back
 * (cmpc_ric_column). z, a gradient q and a column are laid out as [dX ((N+1) NX); dU (N NU)].
 */
#ifndef CMPC_RICCATI_H
#define CMPC_RICCATI_H

#include "cmpc_qp.h"

#define CMPC_NVU (CMPC_N * CMPC_NU)
#define CMPC_NZX ((CMPC_N + 1) * CMPC_NX)
#define CMPC_NZALL (CMPC_NZX + CMPC_NVU)

/* The factorisation (column-major): K_k (NU x NX), L_k (NU x NU lower), P_{k+1} b_k; the sweeps'
   feedforward terms. */
typedef struct {
  cmpc_real K[CMPC_N][CMPC_NU * CMPC_NX], L[CMPC_N][CMPC_NU * CMPC_NU], Pb[CMPC_N][CMPC_NX];
  cmpc_real kk[CMPC_N][CMPC_NU];
} cmpc_ric_t;

/* Factorise the QP's cost and dynamics: 0, or -1 (an Rbar_k not positive definite, or non-finite). */
int cmpc_ric_factor(cmpc_ric_t *r, const cmpc_ocp_qp *qp);

/* The unbounded QP's solution for the gradient g + q (g the QP's own, q extra, laid out as z; q's
   stage-N part replaces gN, so it must hold gN) from dx0: dX, dU. */
void cmpc_ric_sweep(cmpc_ric_t *r, const cmpc_ocp_qp *qp, const cmpc_real *q, const cmpc_real *dx0, cmpc_real *dX,
                    cmpc_real *dU);

/* G a for a = sigma e_var (var of stage k0) into c: backward from k0, forward up to stage kmax (the
   entries of later stages are not written). */
void cmpc_ric_column(cmpc_ric_t *r, const cmpc_ocp_qp *qp, int var, int k0, cmpc_real sigma, int kmax, cmpc_real *c);

#endif
