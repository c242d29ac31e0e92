/* The host's port: the serial stream is stdin/stdout, the timer counts nanoseconds. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "pil_port.h"

static struct timespec started;

void port_init(void) {
    setvbuf(stdout, NULL, _IOFBF, 4096);
}

int port_read(void) {
    int byte = getchar();
    if (byte == EOF) {
        exit(0); /* the host closed the link: the run is over */
    }
    return byte;
}

void port_write(uint8_t byte) {
    (void)putchar(byte);
}

void port_flush(void) {
    (void)fflush(stdout);
}

void timer_start(void) {
    (void)clock_gettime(CLOCK_MONOTONIC, &started);
}

uint32_t timer_stop(void) {
    struct timespec now;
    (void)clock_gettime(CLOCK_MONOTONIC, &now);
    return (uint32_t)((now.tv_sec - started.tv_sec) * 1000000000L + (now.tv_nsec - started.tv_nsec));
}
