/* crazympc MCU: the harness's platform on QEMU's mps2-an386 board (ARM's MPS2 FPGA image AN386: a
 * Cortex-M4F, the STM32F405's core, with 4 MB for code at 0x0 and 4 MB for data at 0x20000000), used
 * only to count the instructions of a build whose RAM does not fit the STM32F405 (the count is the
 * same core's on the same code). No OS: the start-up is mcu_startup.c; newlib's semihosting for I/O.
 *
 * The clock is the CMSDK APB timer 0 at 0x40000000, a 32-bit down-counter clocked at 25 MHz in QEMU's
 * model; with -icount shift=0 (1 ns per instruction) it advances once per 40 instructions, so
 * cmpc_clock() returns 40 x its ticks: instructions to within 40 (checked on a loop of known length).
 */
#include <stdint.h>

#include "cmpc_mcu_startup.h"

extern uint32_t _sstack, _estack;
extern void initialise_monitor_handles(void);

#define CMPC_INSTRUCTIONS_PER_TICK 40u /* 1 GHz virtual clock / 25 MHz timer clock */
#define TIMER0_CTRL (*(volatile uint32_t *)0x40000000u)
#define TIMER0_VALUE (*(volatile uint32_t *)0x40000004u)
#define TIMER0_RELOAD (*(volatile uint32_t *)0x40000008u)

void cmpc_platform_init(void) {
  initialise_monitor_handles();
  TIMER0_RELOAD = 0xFFFFFFFFu;
  TIMER0_VALUE = 0xFFFFFFFFu;
  TIMER0_CTRL = 1u; /* enable */
}

unsigned long cmpc_clock(void) { return (0xFFFFFFFFu - TIMER0_VALUE) * CMPC_INSTRUCTIONS_PER_TICK; }

unsigned long cmpc_calibrate(unsigned long *expected) {
  uint32_t n = 10000;
  *expected = 2u * n;
  unsigned long a = cmpc_clock(), b = cmpc_clock(), c = cmpc_clock();
  __asm volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n));
  unsigned long d = cmpc_clock();
  return (d - c) - (b - a);
}

unsigned long cmpc_stack_peak(void) {
  uint32_t *p = &_sstack;
  while (p < &_estack && *p == CMPC_PAINT) ++p;
  return (unsigned long)((uint32_t)&_estack - (uint32_t)p);
}
