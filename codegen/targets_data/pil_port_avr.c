/* The ATmega328P port (simavr): USART0 at 1 Mbaud with a receive interrupt, the core asleep
 * while it waits for a byte, and the exact cycle counter of smc-design's simavr bridge
 * (GPIOR0: 1 starts, 2 stops; GPIOR1: the count, a byte per read). */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>

#include "pil_port.h"

static volatile uint8_t received[256];
static volatile uint8_t head;
static volatile uint8_t tail;

ISR(USART_RX_vect) {
    received[head] = UDR0;
    head = (uint8_t)(head + 1u);
}

void port_init(void) {
    UCSR0A = (uint8_t)(1u << U2X0);
    UBRR0 = 1u;
    UCSR0C = (uint8_t)(3u << UCSZ00);
    UCSR0B = (uint8_t)((1u << RXEN0) | (1u << TXEN0) | (1u << RXCIE0));
    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
}

int port_read(void) {
    uint8_t byte;
    cli();
    while (head == tail) {
        sleep_enable();
        sei();
        sleep_cpu();
        sleep_disable();
        cli();
    }
    byte = received[tail];
    tail = (uint8_t)(tail + 1u);
    sei();
    return byte;
}

void port_write(uint8_t byte) {
    while ((UCSR0A & (1u << UDRE0)) == 0u) {
    }
    UDR0 = byte;
}

void port_flush(void) {
    while ((UCSR0A & (1u << UDRE0)) == 0u) {
    }
}

void timer_start(void) {
    GPIOR0 = 1u;
}

uint32_t timer_stop(void) {
    uint32_t count;
    GPIOR0 = 2u;
    count = GPIOR1;
    count |= (uint32_t)GPIOR1 << 8;
    count |= (uint32_t)GPIOR1 << 16;
    count |= (uint32_t)GPIOR1 << 24;
    return count;
}
