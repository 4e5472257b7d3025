/* crazympc MCU: the harness that runs the RTI step on a recorded closed-loop sequence (the same file
 * for the firmware under QEMU and for the host), and prints one line per step for
 * crazympc.mcu.run to parse.
 *
 * The sequence (cmpc_sequence.c, generated): the states and references of a closed-loop run of the
 * project's Python controller, and the plan that controller had prepared for each step. Steps: a
 * cold start at the first state (the RTI from hover; printed, then discarded); the plan of step
 * CMPC_SEQ_FIRST loaded and every later step fed the recorded state, chained (open loop: the host and
 * the MCU see the same x0 at every step, each carries its own plan: "S" lines, timed); every step
 * again from its recorded plan ("P" lines); then the faults (a state far outside hard bounds, a
 * non-finite state).
 *
 * Numbers are printed as the hexadecimal bits of their IEEE value (exact, and no printf float
 * support needed): a float as 8 hex digits, a double as 16. cmpc_clock() (the platform: TIM2 under
 * QEMU with -icount shift=0, which counts one per instruction; nanoseconds on the host) times the
 * feedback and the preparation; cmpc_profile[] the phases inside them (CMPC_PROFILE).
 *
 * Lines: "K counted expected" (the clock on a loop of known length), "A arena_used arena_size late_calls init", "C status source qp_iters clocks u" (the cold start),
 * "S k status source qp_iters feedback_clocks prepare_clocks p0 p1 p2 p3 p4 u", "P k status u", "F name status source u
 * u_expected", "M late_calls stack_peak_bytes qp_resolves", "E".
 */
#include <stdio.h>
#include <string.h>

#include "mcu_rti.h"

extern const int CMPC_SEQ_STEPS, CMPC_SEQ_FIRST;
extern const cmpc_real CMPC_SEQ_X[], CMPC_SEQ_XREF[], CMPC_SEQ_PLANS_X[], CMPC_SEQ_PLANS_U[];

#define CMPC_PLAN_X(k) (CMPC_SEQ_PLANS_X + (k) * (CMPC_N + 1) * CMPC_NX)
#define CMPC_PLAN_U(k) (CMPC_SEQ_PLANS_U + (k) * CMPC_N * CMPC_NU)

/* The platform (mcu_platform_*.c). */
unsigned long cmpc_clock(void);
unsigned long cmpc_stack_peak(void);
unsigned long cmpc_calibrate(unsigned long *expected);
void cmpc_platform_init(void);


unsigned long cmpc_profile[5];

static void cmpc_print_real(cmpc_real v) {
  if (sizeof(cmpc_real) == 4) {
    float f = (float)v;
    unsigned int bits;
    memcpy(&bits, &f, 4);
    printf(" %08x", bits);
  } else {
    double d = (double)v;
    unsigned int w[2];
    memcpy(w, &d, 8);
    printf(" %08x%08x", w[1], w[0]); /* little-endian: the high word second in memory */
  }
}

static void cmpc_print_u(const cmpc_real *u) {
  for (int i = 0; i < CMPC_NU; ++i) cmpc_print_real(u[i]);
}

static unsigned long cmpc_overhead(void) {
  unsigned long a = cmpc_clock(), b = cmpc_clock();
  return b - a;
}

/* One fault: the state of the last step with entry `index` set to `value` (the plan's next input,
 * or hover, is what must come out). */
static void cmpc_fault(const char *name, int index, cmpc_real value, const cmpc_real *u_expected) {
  cmpc_real x[CMPC_NX], u[CMPC_NU];
  cmpc_mcu_info info;
  memcpy(x, CMPC_SEQ_X + (CMPC_SEQ_STEPS - 1) * CMPC_NX, sizeof(x));
  x[index] = value;
  int status = cmpc_mcu_feedback_real(x, CMPC_SEQ_XREF + (CMPC_SEQ_STEPS - 1) * CMPC_NX, u);
  cmpc_mcu_last_info(&info);
  printf("F %s %d %d", name, status, info.source);
  cmpc_print_u(u);
  cmpc_print_u(u_expected);
  printf("\n");
}

int main(void) {
  cmpc_platform_init();
  unsigned long arena_used, arena_size, late, oh = cmpc_overhead();
  cmpc_real u[CMPC_NU];
  cmpc_mcu_info info;
  printf("B N=%d NX=%d NU=%d real=%d steps=%d\n", CMPC_N, CMPC_NX, CMPC_NU, (int)sizeof(cmpc_real), CMPC_SEQ_STEPS);
  unsigned long expected_clocks, counted = cmpc_calibrate(&expected_clocks);
  printf("K %lu %lu\n", counted, expected_clocks);
  int init = cmpc_mcu_init();
  cmpc_qp_memory(&arena_used, &arena_size, &late);
  printf("A %lu %lu %lu %d\n", arena_used, arena_size, late, init);
  if (init != 0) return 1;
  unsigned long t0 = cmpc_clock();
  int status = cmpc_mcu_feedback_real(CMPC_SEQ_X, CMPC_SEQ_XREF, u);
  unsigned long t1 = cmpc_clock();
  cmpc_mcu_last_info(&info);
  printf("C %d %d %d %lu", status, info.source, info.qp_iterations, t1 - t0 - oh);
  cmpc_print_u(u);
  printf("\n");
  cmpc_mcu_set_plan_real(CMPC_PLAN_X(CMPC_SEQ_FIRST), CMPC_PLAN_U(CMPC_SEQ_FIRST));
  for (int k = CMPC_SEQ_FIRST; k < CMPC_SEQ_STEPS; ++k) {
    memset(cmpc_profile, 0, sizeof(cmpc_profile));
    unsigned long a = cmpc_clock();
    status = cmpc_mcu_feedback_real(CMPC_SEQ_X + k * CMPC_NX, CMPC_SEQ_XREF + k * CMPC_NX, u);
    unsigned long b = cmpc_clock();
    cmpc_mcu_last_info(&info);
    cmpc_mcu_prepare();
    unsigned long c = cmpc_clock();
    printf("S %d %d %d %d %lu %lu", k, status, info.source, info.qp_iterations, b - a - oh, c - b - oh);
    for (int i = 0; i < 5; ++i) printf(" %lu", cmpc_profile[i]);
    cmpc_print_u(u);
    printf("\n");
  }
  /* Every step again from the recorded plan of that step (one step's error). */
  for (int k = CMPC_SEQ_FIRST; k < CMPC_SEQ_STEPS; ++k) {
    cmpc_mcu_set_plan_real(CMPC_PLAN_X(k), CMPC_PLAN_U(k));
    status = cmpc_mcu_feedback_real(CMPC_SEQ_X + k * CMPC_NX, CMPC_SEQ_XREF + k * CMPC_NX, u);
    printf("P %d %d", k, status);
    cmpc_print_u(u);
    printf("\n");
  }
  /* The faults, after one more solved step: what must come out is the plan's next input. */
  cmpc_real expected[CMPC_NU];
  cmpc_mcu_feedback_real(CMPC_SEQ_X + (CMPC_SEQ_STEPS - 1) * CMPC_NX, CMPC_SEQ_XREF + (CMPC_SEQ_STEPS - 1) * CMPC_NX, u);
  cmpc_mcu_prepare();
  if (!CMPC_SOFT) { /* 50 m/s: far outside a hard velocity bound, the QP is infeasible */
    cmpc_mcu_plan_input(expected);
    cmpc_fault("infeasible", 7, (cmpc_real)50, expected);
    cmpc_mcu_prepare();
  }
  cmpc_mcu_plan_input(expected);
  cmpc_fault("nonfinite", 0, (cmpc_real)0 / (cmpc_real)0, expected);
  cmpc_qp_memory(&arena_used, &arena_size, &late);
  printf("M %lu %lu %lu\n", late, cmpc_stack_peak(), cmpc_qp_resolves());
  printf("E\n");
  return 0;
}
