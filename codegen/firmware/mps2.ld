/*
 * Linker script of the qpmpc test firmware for QEMU's MPS2 boards (mps2-an500, mps2-an386):
 * code and constants in ZBT SSRAM1 at 0x0 (the board's "flash"), data, bss and the stack in
 * ZBT SSRAM2/3 at 0x20000000. No heap, and no `end` symbol: newlib's sbrk needs it, so a
 * firmware that pulled in malloc would not link.
 */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 4M
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}

/* The step's deepest stack is under 1 KB (measured by painting: 912 bytes on figure8, the
   driver's own frames included). The code has no recursion, no variable-length arrays and no
   alloca; the static bound of the call graph is 1.6 KB, 0.7 KB of it libm's reduction of huge
   angles in sin/cos (docs/codegen.md, "Size on a Cortex-M7"). 2 KB keep more than twice the
   measured need (the tests check it) and room for an exception frame (104 bytes with the FPU)
   and a small handler; an integrator with deeper interrupt handlers raises STACK_SIZE. */
STACK_SIZE = 0x800;
ENTRY(Reset_Handler)

SECTIONS
{
    .text :
    {
        KEEP(*(.isr_vector))
        *(.text*)
        *(.rodata*)
        . = ALIGN(8);
    } > FLASH

    .ARM.extab : { *(.ARM.extab* .gnu.linkonce.armextab.*) } > FLASH
    .ARM.exidx : { *(.ARM.exidx* .gnu.linkonce.armexidx.*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : ALIGN(8)
    {
        _sdata = .;
        *(.data*)
        . = ALIGN(8);
        _edata = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : ALIGN(8)
    {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(8);
        _ebss = .;
    } > RAM

    .stack (NOLOAD) : ALIGN(8)
    {
        _sstack = .;
        . = . + STACK_SIZE;
        _estack = .;
    } > RAM
}
