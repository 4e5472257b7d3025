/* crazympc MCU: the host platform of the harness (the same RTI step compiled with the host's gcc):
 * the clock is a monotonic clock in nanoseconds; the stack is not measured. */
#define _POSIX_C_SOURCE 199309L
#include <time.h>

void cmpc_platform_init(void) {}

unsigned long cmpc_clock(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (unsigned long)ts.tv_sec * 1000000000ul + (unsigned long)ts.tv_nsec;
}

unsigned long cmpc_stack_peak(void) { return 0; }

unsigned long cmpc_calibrate(unsigned long *expected) {
  *expected = 0;
  return 0;
}
