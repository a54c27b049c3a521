/* stm32f407vg.ld: STM32F407VG, 1 MiB flash, 128 KiB SRAM (SRAM1 + SRAM2, contiguous),
 * 64 KiB CCM RAM (data only: no DMA, no execution). */
ENTRY(Reset_Handler)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    SRAM  (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}

_estack = ORIGIN(SRAM) + LENGTH(SRAM);   /* full-descending stack at the top of SRAM */
_min_stack = 4K;                         /* link fails if less than this is left */

SECTIONS
{
    .isr_vector : ALIGN(4)
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text : ALIGN(4)
    {
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    _sidata = LOADADDR(.data);
    .data : ALIGN(4)
    {
        _sdata = .;
        *(.data*)
        . = ALIGN(4);
        _edata = .;
    } > SRAM AT > FLASH

    .bss (NOLOAD) : ALIGN(4)
    {
        _sbss = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > SRAM

    .ccmbss (NOLOAD) : ALIGN(4)
    {
        _sccmbss = .;
        *(.ccmbss*)
        . = ALIGN(4);
        _eccmbss = .;
    } > CCM

    .stack_reserve (NOLOAD) : ALIGN(8)
    {
        . = . + _min_stack;
    } > SRAM
}
