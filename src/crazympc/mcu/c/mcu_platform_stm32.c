/* crazympc MCU: the STM32F405 platform of the harness, no OS (the start-up is mcu_startup.c):
 * the instruction clock and newlib's semihosting for I/O (librdimon).
 *
 * The clock is TIM2, a 32-bit timer with prescaler 0. Under QEMU with -icount shift=0 the virtual
 * clock advances 1 ns per instruction and QEMU's STM32F2xx timer model counts at 1 GHz, so TIM2
 * counts one per instruction (checked on a loop of known length: crazympc.mcu.toolchain). On the
 * chip it counts timer clocks (84 MHz APB1 x 2), not instructions.
 */
#include <stdint.h>

#include "cmpc_mcu_startup.h"

extern uint32_t _sstack, _estack;
extern void initialise_monitor_handles(void);

#define RCC_APB1ENR (*(volatile uint32_t *)0x40023840u)
#define TIM2_CR1 (*(volatile uint32_t *)0x40000000u)
#define TIM2_EGR (*(volatile uint32_t *)0x40000014u)
#define TIM2_CNT (*(volatile uint32_t *)0x40000024u)
#define TIM2_PSC (*(volatile uint32_t *)0x40000028u)
#define TIM2_ARR (*(volatile uint32_t *)0x4000002Cu)

void cmpc_platform_init(void) {
  initialise_monitor_handles();
  RCC_APB1ENR |= 1u; /* TIM2 clock */
  TIM2_PSC = 0;
  TIM2_ARR = 0xFFFFFFFFu;
  TIM2_EGR = 1u; /* load the prescaler */
  TIM2_CR1 = 1u;
}

unsigned long cmpc_clock(void) { return TIM2_CNT; }

/* Clocks of a loop of known length (*expected instructions: subs + bne per pass), minus the clock's
 * own overhead (two reads back to back): equal when the clock counts instructions. */
unsigned long cmpc_calibrate(unsigned long *expected) {
  uint32_t n = 10000;
  *expected = 2u * n;
  uint32_t a = TIM2_CNT, b = TIM2_CNT, c = TIM2_CNT;
  __asm volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(n));
  uint32_t d = TIM2_CNT;
  return (d - c) - (b - a);
}

/* Bytes of the stack region ever written (the paint overwritten), from its bottom. */
unsigned long cmpc_stack_peak(void) {
  uint32_t *p = &_sstack;
  while (p < &_estack && *p == CMPC_PAINT) ++p;
  return (unsigned long)((uint32_t)&_estack - (uint32_t)p);
}
