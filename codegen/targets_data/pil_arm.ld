/* Processor-in-the-loop firmware on a Cortex-M board; FLASH_SIZE and RAM_SIZE are given to
 * the linker with --defsym (the target's row). */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = FLASH_SIZE
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = RAM_SIZE
}
ENTRY(reset_handler)
SECTIONS
{
    .isr_vector : { KEEP(*(.isr_vector)) } > FLASH
    .text : { *(.text*) *(.rodata*) . = ALIGN(4); } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _sidata = LOADADDR(.data);
    .data : { _sdata = .; *(.data*) . = ALIGN(4); _edata = .; } > RAM AT > FLASH
    .bss : { _sbss = .; *(.bss*) *(COMMON) . = ALIGN(4); _ebss = .; } > RAM
    end = .;
    _end = .;
    _estack = ORIGIN(RAM) + LENGTH(RAM);
}
