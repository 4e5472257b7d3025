/* crazympc: structured SQP / real-time-iteration QP glue around HPIPM.
 *
 * This file is appended to CasADi-generated code that defines, for one problem,
 *   stage_qp(x[CMPC_NX], u[CMPC_NU], x_next[CMPC_NX], p[CMPC_NP], pi[CMPC_NX] [, nu[CMPC_NC]])
 *       -> A[CMPC_NX*CMPC_NX], B[CMPC_NX*CMPC_NU], b[CMPC_NX], H[CMPC_NZ*CMPC_NZ], g[CMPC_NZ],
 *          C[CMPC_NC*CMPC_NX], D[CMPC_NC*CMPC_NU], c[CMPC_NC] [, Hc[CMPC_NZ*CMPC_NZ]]        (dense, column-major)
 *       (Hc with CMPC_EXACT_HESSIAN; the path multipliers nu with CMPC_PATH_MULTIPLIERS)
 *   term_qp(x[CMPC_NX], pN[CMPC_NPN])                   -> HN[CMPC_NX*CMPC_NX], gN[CMPC_NX]
 *   first_check(x[CMPC_NX], u[CMPC_NU])                 -> x_next[CMPC_NX], c[CMPC_NC]    (the nonlinear successor)
 * and is preceded by #defines of the dimensions and bound data (see crazympc/solvers/hpipm_qp.py).
 * The glue is six files, concatenated in this order after the generated code: cmpc_project.h (the
 * RTI correction's Gauss-Newton step), ocp_sqp.h (this header: the types), ocp_irk.c (the implicit
 * interval of condensed collocation), ocp_rqp.c (the adapter to the Riccati QP), ocp_sqp.c (the
 * QP), ocp_rti.c (the whole real-time iteration step in one call).
 * Builds with CMPC_IRK (condensed collocation) define instead of stage_qp and first_check the
 * pieces of an implicit interval, z = the CMPC_NZC collocation unknowns:
 *   irk_guess(x, u) -> z0;  irk_newton(x, z, u) -> G[CMPC_NZC], Gz[CMPC_NZC*CMPC_NZC];  irk_sens(x, z, u) -> Gw[CMPC_NZC*CMPC_NZ]
 *   stage_post(x, u, x_next, p, z, S[CMPC_NZC*CMPC_NZ]) -> A, B, b, Js[CMPC_NR*CMPC_NZ], rs[CMPC_NR], C, D, c
 *       (S = dz/d(x, u); rs = sqrt(2 W) r the weighted cost residual, Js its Jacobian: H = Js' Js, g = Js' rs)
 *   irk_out(x, z) -> x_next, c
 * and the glue solves G(x, z, u) = 0 by Newton's method and S = -Gz^-1 Gw with BLASFEO's LU.
 * It linearises the OCP around (X, U) (preparation), then solves the QP in deviations with
 * HPIPM's Riccati-based interior point method once the initial state is known (feedback);
 * cmpc_step does the feedback, the full step and the RTI bound correction in one call;
 * cmpc_rti_step (ocp_rti.c) one whole real-time iteration step: references, feedback, input, shift
 * and the next preparation.
 */
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <hpipm_d_ocp_qp_dim.h>
#include <hpipm_d_ocp_qp.h>
#include <hpipm_d_ocp_qp_sol.h>
#include <hpipm_d_ocp_qp_ipm.h>
#include <hpipm_d_part_cond.h>

#define CMPC_NZ (CMPC_NX + CMPC_NU)
#define CMPC_MAX_THREADS 8
#ifdef _OPENMP
#include <omp.h>
#endif
#ifndef CMPC_IRK
#define CMPC_IRK 0
#endif
#ifndef CMPC_QP_RICCATI
#define CMPC_QP_RICCATI 0
#endif
/* The feedback's statuses of the Riccati QP's failures (HPIPM's are 0-3; cmpc_qp_riccati.c's exits). */
#define CMPC_RQP_FACTOR_FAILED 8
#define CMPC_RQP_INFEASIBLE 6
#define CMPC_RQP_WORKING_SET_FULL 7
#if CMPC_IRK
#include <blasfeo_d_aux.h>
#include <blasfeo_d_blasfeo_api.h>
/* One thread's work of the implicit interval: Gz packed and factorised (P Gz = L U), right-hand sides. */
typedef struct {
  struct blasfeo_dmat J, LU, rhs, sol, Jt, H, zero; /* zero: never written (the product's C term) */
  void *mem;
  double Js[CMPC_NR * CMPC_NZ], rs[CMPC_NR];
  int ipiv[CMPC_NZC];
  double z[CMPC_NZC], G[CMPC_NZC], Gz[CMPC_NZC * CMPC_NZC], Gw[CMPC_NZC * CMPC_NZ], S[CMPC_NZC * CMPC_NZ];
} cmpc_irk_t;
#endif

/* One stage's linearisation, as stage_qp writes it. */
typedef struct {
  double A[CMPC_NX * CMPC_NX], B[CMPC_NX * CMPC_NU], b[CMPC_NX], H[CMPC_NZ * CMPC_NZ], g[CMPC_NZ];
  double C[CMPC_NC * CMPC_NX + 1], D[CMPC_NC * CMPC_NU + 1], c[CMPC_NC + 1];
#if CMPC_EXACT_HESSIAN
  double Hc[CMPC_NZ * CMPC_NZ]; /* the dynamics' curvature: the exact Hessian is H + theta Hc */
#endif
} cmpc_stage_t;

/* The real-time iteration's own state (ocp_rti.c): the point the next QP is linearised at, its
   references, and where a step writes the solution, the input and its statistics (bound once). */
#define CMPC_NLAMC (CMPC_N * CMPC_NC + 1)
#define CMPC_RTI_STATS 20
typedef struct {
  double X[(CMPC_N + 1) * CMPC_NX], U[CMPC_N * CMPC_NU], LAM[CMPC_N * CMPC_NX], LAMC[CMPC_NLAMC];
  double P[CMPC_N * CMPC_NP], PN[CMPC_NX], Pnew[CMPC_N * CMPC_NP], PNnew[CMPC_NX], x0[CMPC_NX];
  int prepared;   /* a linearisation point is loaded (cmpc_rti_start, or the last step succeeded) */
  int linearised; /* ... and its preparation succeeded */
  double tol;     /* the bound correction's threshold (0: off) */
  double *Xs, *Us, *LAMs, *LAMCs, *u, *stats; /* the caller's buffers (cmpc_rti_bind) */
} cmpc_rti_t;

typedef struct {
  struct d_ocp_qp_dim dim;
  struct d_ocp_qp qp;
  struct d_ocp_qp_sol sol;
  /* The interior-point settings and workspace: [0] the configured preset, [1] the endgame one
     (cmpc_use_endgame), each with the same tolerances. */
  struct d_ocp_qp_ipm_arg args[2];
  struct d_ocp_qp_ipm_ws wss[2];
  struct d_ocp_qp_ipm_arg *arg; /* the ones in use */
  struct d_ocp_qp_ipm_ws *ws;
  int endgame;
  void *mem_dim, *mem_qp, *mem_sol, *mem_arg[2], *mem_ws[2];
  /* HPIPM's partial condensing (n2 > 0: the IPM solves the QP condensed to n2 stages, pqp, whose
     solution is expanded into sol); cond_stale: the matrices changed since the last condensing. */
  int n2, cond_stale;
  int block[CMPC_N + 1];
  struct d_ocp_qp_dim pdim;
  struct d_ocp_qp pqp;
  struct d_ocp_qp_sol psol;
  struct d_part_cond_qp_arg pc_arg;
  struct d_part_cond_qp_ws pc_ws;
  void *mem_pdim, *mem_pqp, *mem_psol, *mem_pc_arg, *mem_pc_ws;
  struct d_ocp_qp_dim *ipm_dim; /* the dimensions the IPM works on: dim, or pdim */
  const casadi_real **sarg;
  casadi_real **sres;
  casadi_int *iw;
  casadi_real *w;
  /* Per-thread work of the stage evaluations (thread 0 uses the ones above), and their outputs. */
  int threads;
  const casadi_real **targ[CMPC_MAX_THREADS];
  casadi_real **tres[CMPC_MAX_THREADS];
  casadi_int *tiw[CMPC_MAX_THREADS];
  casadi_real *tw[CMPC_MAX_THREADS];
  cmpc_stage_t stage[CMPC_N];
  double xbar0[CMPC_NX];
  double gapmax;
  double xf[CMPC_NX], cf[CMPC_NC + 1], B0[CMPC_NX * CMPC_NU];
  double theta; /* exact-Hessian builds: the weight of the curvature in the QP's Hessian (1: exact, 0: Gauss-Newton) */
  double g[CMPC_NZ]; /* the terminal gradient */
  double Q[CMPC_NX * CMPC_NX], S[CMPC_NU * CMPC_NX], R[CMPC_NU * CMPC_NU];
  double lo[CMPC_NX + CMPC_NC + 1], hi[CMPC_NX + CMPC_NC + 1];
  int idx[CMPC_NX + CMPC_NC + CMPC_NU + 1];
  double Z[CMPC_NBX + CMPC_NC + 1], zlin[CMPC_NBX + CMPC_NC + 1], zero[CMPC_NBX + CMPC_NC + CMPC_NX + 1];
  double dX[(CMPC_N + 1) * CMPC_NX], dU[CMPC_N * CMPC_NU], PI[CMPC_N * CMPC_NX], NUC[CMPC_N * CMPC_NC + 1]; /* cmpc_step's QP solution */
#if CMPC_IRK
  cmpc_irk_t irk[CMPC_MAX_THREADS];
#endif
#if CMPC_QP_RICCATI
  /* The same QP for the project's Riccati QP (cmpc_qp.h, cmpc_qp_riccati.c; solver.qp_solver =
     riccati), which then solves every feedback instead of HPIPM; rqp_ready: its factorisation
     succeeded. */
  cmpc_ocp_qp rqp;
  cmpc_rqp_t rqs;
  int rqp_ready;
#endif
  cmpc_rti_t rti;
} cmpc_t;

static int cmpc_nbx(int k) { return k == 0 ? CMPC_NX : CMPC_NBX; }
static int cmpc_ng(int k) { return k == CMPC_N ? 0 : CMPC_NC; }
static int cmpc_ns(int k) {
  if (!CMPC_SOFT) return 0;
  return k == 0 ? CMPC_NC : (k == CMPC_N ? CMPC_NBX : CMPC_NBX + CMPC_NC);
}

typedef int (*cmpc_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);

static void cmpc_grow_work(casadi_int *sz, cmpc_work_fn work) {
  casadi_int n[4];
  work(n, n + 1, n + 2, n + 3);
  for (int i = 0; i < 4; ++i)
    if (n[i] > sz[i]) sz[i] = n[i];
}


/* Seconds on a monotonic clock (the glue's own timing of HPIPM's solves). */
static double cmpc_now(void) {
  struct timespec ts;
#ifdef CLOCK_MONOTONIC
  clock_gettime(CLOCK_MONOTONIC, &ts);
#else
  timespec_get(&ts, TIME_UTC);
#endif
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

