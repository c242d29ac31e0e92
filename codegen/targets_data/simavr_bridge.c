/*
 * smc-design's bridge to simavr: runs an AVR firmware (ELF) and joins its USART0 to this
 * program's stdin and stdout, byte for byte, so that a host program can talk to the firmware
 * as over a serial cable. It also gives the firmware an exact cycle counter: a write of 1 to
 * GPIOR0 starts it, a write of 2 stops it and latches the cycles in between, and four reads of
 * GPIOR1 return the latched count, least significant byte first.
 *
 * Usage: simavr_bridge FIRMWARE.elf MCU FREQUENCY_HZ
 * Exit codes: 0 when stdin closes, 2 when the firmware crashes or stops, 3 on bad arguments.
 */
#include <errno.h>
#include <poll.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

#include "simavr_common.h"

#define GPIOR0_ADDRESS 0x3E
#define GPIOR1_ADDRESS 0x4A

static avr_cycle_count_t started;
static uint32_t latched;
static int latched_byte;
static int in_flight;
static uint8_t outgoing[4096];
static size_t outgoing_length;

static void flush_output(void) {
    size_t done = 0;
    while (done < outgoing_length) {
        ssize_t n = write(STDOUT_FILENO, outgoing + done, outgoing_length - done);
        if (n < 0 && errno == EINTR) {
            continue;
        }
        if (n <= 0) {
            exit(0); /* the host is gone */
        }
        done += (size_t)n;
    }
    outgoing_length = 0;
}

static void uart_output(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)param;
    if (outgoing_length == sizeof(outgoing)) {
        flush_output();
    }
    outgoing[outgoing_length++] = (uint8_t)value;
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    (void)param;
    in_flight = 0;
}

static void counter_control(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param) {
    (void)addr;
    (void)param;
    if (v == 1) {
        started = avr->cycle;
    } else if (v == 2) {
        latched = (uint32_t)(avr->cycle - started);
        latched_byte = 0;
    }
}

static uint8_t counter_read(struct avr_t *avr, avr_io_addr_t addr, void *param) {
    uint8_t byte = (uint8_t)(latched >> (8 * (latched_byte & 3)));
    (void)avr;
    (void)addr;
    (void)param;
    latched_byte++;
    return byte;
}

int main(int argc, char **argv) {
    avr_t *avr;
    avr_irq_t *input;
    uint8_t incoming[256];
    size_t incoming_length = 0, incoming_next = 0;
    if (argc != 4) {
        fprintf(stderr, "usage: %s FIRMWARE.elf MCU FREQUENCY_HZ\n", argv[0]);
        return 3;
    }
    avr = made_avr(argv[1], argv[2], argv[3]);
    if (avr == NULL) {
        return 3;
    }
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_output, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_register_io_write(avr, GPIOR0_ADDRESS, counter_control, NULL);
    avr_register_io_read(avr, GPIOR1_ADDRESS, counter_read, NULL);
    for (;;) {
        int state;
        if (!in_flight && incoming_next < incoming_length) {
            /* one byte at a time: simavr says (xon) when its receiver has taken it */
            in_flight = 1;
            avr_raise_irq(input, incoming[incoming_next++]);
        }
        if (avr->state == cpu_Sleeping && !in_flight && incoming_next == incoming_length) {
            /* the firmware waits for the host: hand over what it wrote, then wait for more */
            struct pollfd wait = {STDIN_FILENO, POLLIN, 0};
            ssize_t n;
            flush_output();
            if (poll(&wait, 1, -1) < 0 && errno != EINTR) {
                return 0;
            }
            n = read(STDIN_FILENO, incoming, sizeof(incoming));
            if (n <= 0) {
                return 0; /* the host closed the link: the run is over */
            }
            incoming_length = (size_t)n;
            incoming_next = 0;
            continue;
        }
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            flush_output();
            fprintf(stderr, "the AVR firmware %s at cycle %llu\n",
                    state == cpu_Crashed ? "crashed" : "stopped",
                    (unsigned long long)avr->cycle);
            return 2;
        }
    }
}
