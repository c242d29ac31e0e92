/* Start-up of the processor-in-the-loop firmware on a Cortex-M: copy .data, clear .bss,
 * enable the FPU where there is one, and run main. */
#include <stdint.h>

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern int main(void);

void reset_handler(void);
void default_handler(void);

void reset_handler(void) {
    uint32_t *src = &_sidata;
    uint32_t *dst = &_sdata;
    while (dst < &_edata) {
        *dst++ = *src++;
    }
    for (dst = &_sbss; dst < &_ebss; ++dst) {
        *dst = 0u;
    }
#if defined(__ARM_FP)
    *((volatile uint32_t *)0xE000ED88UL) |= (0xFUL << 20); /* CPACR: CP10, CP11 */
    __asm volatile("dsb\n\tisb");
#endif
    (void)main();
    for (;;) {
    }
}

void default_handler(void) {
    for (;;) {
    }
}

#include "cortex_m_vectors.h"
