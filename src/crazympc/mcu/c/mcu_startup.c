/* crazympc MCU: the bare-metal start of both Cortex-M4F boards (no OS): the vector table and the reset
 * handler (the FPU enabled in CPACR before main, .data copied, .bss zeroed, the stack painted with
 * CMPC_PAINT for the harness's stack measure), then main and exit through newlib's semihosting.
 * The board's clock and I/O set-up are in mcu_platform_<board>.c.
 */
#include <stdint.h>

#include "cmpc_mcu_startup.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _sstack, _estack;
extern int main(void);
extern void exit(int status);

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

void Reset_Handler(void) {
  SCB_CPACR |= 0xFu << 20; /* CP10, CP11: full access to the FPU */
  __asm volatile("dsb\n\tisb");
  uint32_t *src = &_sidata, *dst = &_sdata;
  while (dst < &_edata) *dst++ = *src++;
  for (dst = &_sbss; dst < &_ebss;) *dst++ = 0;
  uint32_t sp;
  __asm volatile("mov %0, sp" : "=r"(sp));
  for (dst = &_sstack; (uint32_t)dst < sp - 64u;) *dst++ = CMPC_PAINT;
  exit(main());
}

static void Default_Handler(void) {
  for (;;) {
  }
}

__attribute__((section(".isr_vector"), used)) static const void *const cmpc_vectors[16] = {
    &_estack,        (const void *)Reset_Handler, (const void *)Default_Handler, (const void *)Default_Handler,
    (const void *)Default_Handler, (const void *)Default_Handler, (const void *)Default_Handler, 0, 0, 0, 0,
    (const void *)Default_Handler, (const void *)Default_Handler, 0, (const void *)Default_Handler,
    (const void *)Default_Handler};

