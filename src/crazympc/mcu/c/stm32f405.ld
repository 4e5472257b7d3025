/* crazympc MCU: the STM32F405's memory (the Crazyflie 2.1's chip): 1 MB flash at 0x08000000 and
 * 192 KB of RAM: on the chip 128 KB SRAM at 0x20000000 plus 64 KB core-coupled RAM (CCM) at
 * 0x10000000; QEMU's netduinoplus2 models the 192 KB as one SRAM at 0x20000000 and no CCM, so this
 * script does too (a firmware would put the QP's arena, which no DMA touches, in the CCM). RAM
 * holds .data and .bss from the bottom, the stack region (CMPC_STACK_BYTES, given to the linker,
 * painted at reset to measure its peak) at the top, and newlib's heap between them (the harness's
 * I/O only: the controller allocates nothing from it). */
MEMORY
{
  FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 1024K
  RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 192K
}
ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);
_sstack = _estack - CMPC_STACK_BYTES;
SECTIONS
{
  .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
  .text : { *(.text*) *(.rodata*) KEEP(*(.init)) KEEP(*(.fini)) . = ALIGN(4); } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .init_array : { KEEP(*(.init_array*)) } > FLASH
  .fini_array : { KEEP(*(.fini_array*)) } > FLASH
  _sidata = LOADADDR(.data);
  .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
  .bss (NOLOAD) : { _sbss = .; __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(8); _ebss = .; __bss_end__ = .; } > RAM
  end = .; _end = .;
  ASSERT(end <= _sstack, "crazympc: .data + .bss do not fit in RAM beside the stack")
}
