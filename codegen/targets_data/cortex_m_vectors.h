/* The Cortex-M vector table of smc-design's start-up files: the initial stack pointer, the
 * reset handler, and every exception on a handler that stops (there are no interrupts). */
#ifndef CORTEX_M_VECTORS_H
#define CORTEX_M_VECTORS_H

__attribute__((section(".isr_vector"), used)) void (*const vector_table[16])(void) = {
    (void (*)(void))(&_estack), reset_handler, default_handler, default_handler,
    default_handler, default_handler, default_handler, 0, 0, 0, 0, default_handler,
    default_handler, 0, default_handler, default_handler,
};

#endif
