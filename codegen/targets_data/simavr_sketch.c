/*
 * smc-design's driver of an Arduino sketch in simavr: runs the firmware (ELF), feeds the lines
 * of a text file to its USART0, one line at a time, and writes everything the sketch prints to
 * stdout. The first line goes once the sketch has printed the last line of its banner ("# out:
 * ...", sketch.ino.j2's setup): a line fed while setup() still prints overran the Uno's 64-byte
 * receive buffer and reached the sketch garbled. Each next line goes once the sketch has
 * answered the one before with a line that does not start with '#' (its comments). Unlike
 * simavr_bridge.c it never waits for the host: the sketch's timer runs on while nothing comes
 * in.
 *
 * Usage: simavr_sketch FIRMWARE.elf MCU FREQUENCY_HZ LINES SECONDS
 * Exit codes: 0 when every line is answered, 2 when the firmware crashes or stops, 3 on bad
 * arguments, 4 when SECONDS of simulated time pass first.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

#include "simavr_common.h"

static int in_flight;        /* a byte handed to the USART, not yet taken */
static int ready;            /* the sketch has printed its banner's last line */
static char start[8];        /* the first characters of the line being printed */
static size_t start_length;
static const char BANNER_END[] = "# out:";
static long answers;         /* lines printed that are not comments */
static int line_has_text;    /* the line being printed has a character other than CR */
static int line_is_comment;  /* ... and its first one is '#' */

static void uart_output(struct avr_irq_t *irq, uint32_t value, void *param) {
    const char c = (char)value;
    (void)irq;
    (void)param;
    putchar(c);
    if (c == '\n') {
        if (line_has_text && !line_is_comment) {
            answers++;
        }
        if (start_length >= sizeof BANNER_END - 1
            && memcmp(start, BANNER_END, sizeof BANNER_END - 1) == 0) {
            ready = 1;
        }
        line_has_text = 0;
        line_is_comment = 0;
        start_length = 0;
    } else if (c != '\r') {
        if (start_length < sizeof start) {
            start[start_length++] = c;
        }
        if (!line_has_text) {
            line_is_comment = c == '#';
        }
        line_has_text = 1;
    }
}

static void uart_xon(struct avr_irq_t *irq, uint32_t value, void *param) {
    (void)irq;
    (void)value;
    (void)param;
    in_flight = 0;
}

static char *read_file(const char *path, size_t *length) {
    FILE *file = fopen(path, "rb");
    char *text = NULL;
    size_t size = 0, capacity = 0, n;
    if (file == NULL) {
        return NULL;
    }
    do {
        if (size == capacity) {
            char *grown;
            capacity = capacity ? 2 * capacity : 4096;
            grown = realloc(text, capacity);
            if (grown == NULL) {
                free(text);
                fclose(file);
                return NULL;
            }
            text = grown;
        }
        n = fread(text + size, 1, capacity - size, file);
        size += n;
    } while (n > 0);
    fclose(file);
    *length = size;
    return text;
}

int main(int argc, char **argv) {
    avr_t *avr;
    avr_irq_t *input;
    char *lines;
    size_t length = 0, next = 0;
    long fed = 0; /* lines handed over whole */
    avr_cycle_count_t limit;
    if (argc != 6) {
        fprintf(stderr, "usage: %s FIRMWARE.elf MCU FREQUENCY_HZ LINES SECONDS\n", argv[0]);
        return 3;
    }
    lines = read_file(argv[4], &length);
    if (lines == NULL) {
        fprintf(stderr, "cannot read the lines %s\n", argv[4]);
        return 3;
    }
    avr = made_avr(argv[1], argv[2], argv[3]);
    if (avr == NULL) {
        return 3;
    }
    limit = (avr_cycle_count_t)(strtod(argv[5], NULL) * avr->frequency);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT),
                            uart_output, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON),
                            uart_xon, NULL);
    input = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    for (;;) {
        int state;
        if (next == length && answers >= fed) {
            fflush(stdout);
            return 0;
        }
        if (ready && !in_flight && next < length && answers >= fed) {
            in_flight = 1;
            if (lines[next] == '\n') {
                fed++;
            }
            avr_raise_irq(input, (uint8_t)lines[next++]);
        }
        state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            fflush(stdout);
            fprintf(stderr, "the AVR firmware %s at cycle %llu\n",
                    state == cpu_Crashed ? "crashed" : "stopped",
                    (unsigned long long)avr->cycle);
            return 2;
        }
        if (avr->cycle > limit) {
            fflush(stdout);
            fprintf(stderr, "%ld of %ld lines answered in %s s of simulated time\n", answers,
                    fed, argv[5]);
            return 4;
        }
    }
}
