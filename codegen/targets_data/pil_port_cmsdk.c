/* The MPS2 boards' port (QEMU mps2-an386, Cortex-M4F): CMSDK APB UART0 and the SysTick timer
 * on the processor clock, which under `-icount` advances with the instructions executed. */
#include "pil_port.h"

#define UART0_DATA (*(volatile uint32_t *)0x40004000UL)
#define UART0_STATE (*(volatile uint32_t *)0x40004004UL)
#define UART0_CTRL (*(volatile uint32_t *)0x40004008UL)
#define UART0_BAUDDIV (*(volatile uint32_t *)0x40004010UL)
#define SYST_CSR (*(volatile uint32_t *)0xE000E010UL)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014UL)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018UL)

static uint32_t started;

void port_init(void) {
    UART0_BAUDDIV = 16u;
    UART0_CTRL = 3u; /* TX and RX enabled */
    SYST_RVR = 0x00FFFFFFUL;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enabled, processor clock, no interrupt */
}

int port_read(void) {
    while ((UART0_STATE & 2u) == 0u) {
    }
    return (int)(UART0_DATA & 0xFFu);
}

void port_write(uint8_t byte) {
    while ((UART0_STATE & 1u) != 0u) {
    }
    UART0_DATA = byte;
}

void port_flush(void) {
}

void timer_start(void) {
    started = SYST_CVR;
}

uint32_t timer_stop(void) {
    uint32_t now = SYST_CVR;
    return (started - now) & 0x00FFFFFFUL; /* it counts down */
}
