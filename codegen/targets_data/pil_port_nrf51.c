/* The nRF51 port (QEMU microbit, Cortex-M0): UART0, and TIMER0 at 16 MHz in 32-bit mode,
 * which under `-icount` advances with the instructions executed. */
#include "pil_port.h"

#define UART0_REG(offset) (*(volatile uint32_t *)(0x40002000UL + (offset)))
#define TIMER0_REG(offset) (*(volatile uint32_t *)(0x40008000UL + (offset)))
#define UART_STARTRX 0x000u
#define UART_STARTTX 0x008u
#define UART_RXDRDY 0x108u
#define UART_TXDRDY 0x11Cu
#define UART_ENABLE 0x500u
#define UART_RXD 0x518u
#define UART_TXD 0x51Cu
#define TIMER_START 0x000u
#define TIMER_CAPTURE0 0x040u
#define TIMER_MODE 0x504u
#define TIMER_BITMODE 0x508u
#define TIMER_PRESCALER 0x510u
#define TIMER_CC0 0x540u

static uint32_t started;
static int transmitted;

static uint32_t timer_now(void) {
    TIMER0_REG(TIMER_CAPTURE0) = 1u;
    return TIMER0_REG(TIMER_CC0);
}

void port_init(void) {
    UART0_REG(UART_ENABLE) = 4u;
    UART0_REG(UART_STARTRX) = 1u;
    UART0_REG(UART_STARTTX) = 1u;
    TIMER0_REG(TIMER_MODE) = 0u;      /* timer */
    TIMER0_REG(TIMER_BITMODE) = 3u;   /* 32 bits */
    TIMER0_REG(TIMER_PRESCALER) = 0u; /* 16 MHz */
    TIMER0_REG(TIMER_START) = 1u;
}

int port_read(void) {
    while (UART0_REG(UART_RXDRDY) == 0u) {
    }
    UART0_REG(UART_RXDRDY) = 0u;
    return (int)(UART0_REG(UART_RXD) & 0xFFu);
}

void port_write(uint8_t byte) {
    if (transmitted) {
        while (UART0_REG(UART_TXDRDY) == 0u) {
        }
    }
    UART0_REG(UART_TXDRDY) = 0u;
    UART0_REG(UART_TXD) = byte;
    transmitted = 1;
}

void port_flush(void) {
}

void timer_start(void) {
    started = timer_now();
}

uint32_t timer_stop(void) {
    return timer_now() - started;
}
