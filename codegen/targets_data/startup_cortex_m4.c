/* Minimal Cortex-M4F start-up for running a test-vector program on QEMU (mps2-an386) with
 * semihosting: a vector table whose reset handler enables the FPU and enters newlib's crt0. */
extern void _start(void);
extern unsigned long _estack;

void reset_handler(void);
void default_handler(void);

void reset_handler(void) {
    /* CPACR: full access to CP10 and CP11, the single-precision FPU */
    *((volatile unsigned long *)0xE000ED88UL) |= (0xFUL << 20);
    __asm volatile("dsb\n\tisb");
    _start();
    for (;;) {
    }
}

void default_handler(void) {
    for (;;) {
    }
}

#include "cortex_m_vectors.h"
