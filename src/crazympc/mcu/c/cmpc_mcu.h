/* crazympc on the microcontroller: the real-time iteration (RTI) of the project's NMPC as one C call
 * per control period, for a firmware out-of-tree controller (no OS, no heap after init).
 *
 * One control period:
 *
 *     float u[4];
 *     int status = cmpc_mcu_feedback(x, x_ref, u);  (send u to the motors now)
 *     cmpc_mcu_prepare();                          (linearise for the next period)
 *
 * or cmpc_mcu_step(x, x_ref, u), which is both. x: the state (13: position m, quaternion w x y z,
 * velocity m/s, body rates rad/s; docs/model.md), x_ref: the set-point state (13), u: the motor
 * speeds to apply, krpm (4). The references of every node are x_ref and the OCP's input reference.
 *
 * The feedback solves the prepared QP for the measured state and takes the full step; the
 * preparation shifts the plan by one period and linearises the dynamics and the cost along it
 * (CasADi-generated code) and condenses the QP (cmpc_qp.h). The first feedback after
 * cmpc_mcu_init() has no plan: it starts the real-time iteration at hover (every node at x, every
 * input the hover input) and solves one QP like any period (a converged first solve, as the host
 * controller's IPOPT start, is no real-time work), unless cmpc_mcu_set_plan() loaded a plan.
 *
 * A failed QP is never applied: the status says why, and u is the previous plan's next input
 * (the input the last solved QP planned for this period), or the hover input once that plan is used
 * up (CMPC_N failed periods in a row) or when there is none (CMPC_MCU_FROM_PLAN / _FROM_HOVER in
 * cmpc_mcu_info.source). The plan is then shifted and linearised again, so that a later period can
 * succeed.
 *
 * Every buffer is static (sized at code generation by the problem's CMPC_* constants); the QP
 * solver's workspace is allocated once by cmpc_mcu_init() from a static arena (mcu_qp_daqp.c).
 */
#ifndef CMPC_MCU_H
#define CMPC_MCU_H

#define CMPC_MCU_NX 13
#define CMPC_MCU_NU 4

/* The statuses of cmpc_mcu_feedback and cmpc_mcu_step. */
enum cmpc_mcu_status {
  CMPC_MCU_OK = 0,              /* the QP was solved: u is its first input */
  CMPC_MCU_QP_FAILED = 1,       /* the QP was not solved (infeasible, iteration limit, cycling, its
                                   condensed Hessian not positive definite in float32): fallback u */
  CMPC_MCU_NONFINITE = 2,       /* a non-finite state or reference, linearisation or step: fallback u */
  CMPC_MCU_NOT_INITIALISED = 3  /* cmpc_mcu_init() was not called or failed: hover u */
};

/* Where the input of the last feedback came from. */
enum cmpc_mcu_source { CMPC_MCU_FROM_SOLUTION = 0, CMPC_MCU_FROM_PLAN = 1, CMPC_MCU_FROM_HOVER = 2 };

/* What the last feedback did. */
typedef struct {
  int status;        /* enum cmpc_mcu_status */
  int source;        /* enum cmpc_mcu_source */
  int qp_status;     /* the QP solver's own exit code (cmpc_qp.h: > 0 solved) */
  int qp_iterations; /* the QP solver's iterations in this feedback */
  int corrected;     /* hard bounds: 1 when the first input was corrected back inside a bound */
  int plan_age;      /* failed periods since the last solved QP */
} cmpc_mcu_info;

/* Allocate and set up everything (once). Returns 0, or -1 when the QP workspace does not fit. */
int cmpc_mcu_init(void);

/* The input for the measured state x and reference x_ref; returns an enum cmpc_mcu_status. */
int cmpc_mcu_feedback(const float x[CMPC_MCU_NX], const float x_ref[CMPC_MCU_NX], float u[CMPC_MCU_NU]);

/* Shift the plan and linearise for the next period (with the last feedback's reference). Returns 0,
 * or CMPC_MCU_NONFINITE / CMPC_MCU_QP_FAILED when the linearisation or the QP's preparation failed
 * (the next feedback tries again, and falls back if it fails too). */
int cmpc_mcu_prepare(void);

/* cmpc_mcu_feedback then cmpc_mcu_prepare. Returns the feedback's status. */
int cmpc_mcu_step(const float x[CMPC_MCU_NX], const float x_ref[CMPC_MCU_NX], float u[CMPC_MCU_NU]);

/* Start from a plan instead of a cold start: nodes X ((CMPC_N+1) x 13, node by node) and inputs U
 * (CMPC_N x 4), linearised at the next cmpc_mcu_feedback for its reference. Returns 0, or
 * CMPC_MCU_NONFINITE (nothing loaded). */
int cmpc_mcu_set_plan(const float *X, const float *U);

/* What the last feedback did. */
void cmpc_mcu_last_info(cmpc_mcu_info *info);

#endif
