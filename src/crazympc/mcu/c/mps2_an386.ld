/* crazympc MCU: QEMU's mps2-an386 (Cortex-M4F): code in the 4 MB SSRAM at 0x0, data in the 4 MB at
 * 0x20000000; the stack region (CMPC_STACK_BYTES) at the top of the data RAM, painted at reset. Only
 * for counting the instructions of builds too large for the STM32F405 (mcu_platform_mps2.c). */
MEMORY
{
  CODE (rx) : ORIGIN = 0x00000000, LENGTH = 4096K
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4096K
}
ENTRY(Reset_Handler)
_estack = ORIGIN(RAM) + LENGTH(RAM);
_sstack = _estack - CMPC_STACK_BYTES;
SECTIONS
{
  .isr_vector : { KEEP(*(.isr_vector)) } > CODE
  .text : { *(.text*) *(.rodata*) KEEP(*(.init)) KEEP(*(.fini)) . = ALIGN(4); } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  .init_array : { KEEP(*(.init_array*)) } > CODE
  .fini_array : { KEEP(*(.fini_array*)) } > CODE
  _sidata = LOADADDR(.data);
  .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > CODE
  .bss (NOLOAD) : { _sbss = .; __bss_start__ = .; *(.bss*) *(COMMON) . = ALIGN(8); _ebss = .; __bss_end__ = .; } > RAM
  end = .; _end = .;
  ASSERT(end <= _sstack, "crazympc: .data + .bss do not fit in RAM beside the stack")
}
