/*
 * What smc-design's two simavr drivers share (simavr_bridge.c for the processor-in-the-loop
 * firmware, simavr_sketch.c for an Arduino sketch): an AVR made from an ELF firmware, with
 * simavr's messages on stderr, no sleeping in real time, and USART0 not echoed to stdout.
 */
#ifndef SMC_SIMAVR_COMMON_H
#define SMC_SIMAVR_COMMON_H

#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <simavr/avr_uart.h>
#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

/* simavr's messages (its loader's among them) would mix with the firmware's bytes on stdout */
static void to_stderr(struct avr_t *avr, const int level, const char *format, va_list ap) {
    (void)avr;
    if (level <= LOG_ERROR) {
        vfprintf(stderr, format, ap);
    }
}

/* simavr sleeps in real time while the core sleeps; the drivers decide what a sleep waits for */
static void no_sleep(struct avr_t *avr, avr_cycle_count_t how_long) {
    (void)avr;
    (void)how_long;
}

/* The AVR of `mcu` at `frequency` Hz running `path`, or NULL (said on stderr). */
static avr_t *made_avr(const char *path, const char *mcu, const char *frequency) {
    static elf_firmware_t firmware;
    uint32_t flags = 0;
    avr_t *avr;
    avr_global_logger_set(to_stderr);
    memset(&firmware, 0, sizeof(firmware));
    if (elf_read_firmware(path, &firmware) != 0) {
        fprintf(stderr, "cannot read the firmware %s\n", path);
        return NULL;
    }
    avr = avr_make_mcu_by_name(mcu);
    if (avr == NULL) {
        fprintf(stderr, "simavr has no MCU %s\n", mcu);
        return NULL;
    }
    avr_init(avr);
    avr_load_firmware(avr, &firmware);
    avr->frequency = (uint32_t)strtoul(frequency, NULL, 10);
    avr->sleep = no_sleep;
    avr->log = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    return avr;
}

#endif
