/*
 * Processor-in-the-loop firmware of smc-design: the generated controller, called once per
 * request frame received over the serial port, with the reply carrying its command, its state,
 * the time the call took (timer ticks of the port) and the stack it used.
 *
 * Frames, little-endian: 0xA5 0x5A, type (1 byte), payload length (2 bytes), payload,
 * CRC-16/CCITT-FALSE of type, length and payload (2 bytes).
 *   'H' hello  ()                     -> 'H' (real bytes, n_x, n_r, n_u, n_c, version,
 *                                            ticks u32 of an empty timed call)
 *   'I' init   (x)                    -> 'I' (c)             the state as the design starts it
 *   'S' step   (k u32, dt, x, r)      -> 'S' (k u32, ticks u32, stack u16, code u8, 0, u, c)
 *   anything wrong with a request     -> 'E' (k u32 of the last step, reason u8)
 * The layout is fixed text; pil_config.h (written by smc-design from the checked names of the
 * package and numbers) says which controller it calls.
 */
#include <stdint.h>
#include <string.h>

#include "pil_config.h"
#include "pil_port.h"

#define PIL_VERSION 1u
#define PIL_REASON_CHECKSUM 1u
#define PIL_REASON_LENGTH 2u
#define PIL_REASON_TYPE 3u

static uint8_t pil_frame[PIL_MAX_PAYLOAD + 8u];
static uint32_t pil_last_request;
static PIL_PARAMS pil_parameters;
#if PIL_HAS_STATE
static PIL_STATE pil_memory;
#endif

static uint16_t pil_crc(uint16_t crc, uint8_t byte) {
    uint8_t bit;
    crc = (uint16_t)(crc ^ (uint16_t)((uint16_t)byte << 8));
    for (bit = 0u; bit < 8u; ++bit) {
        crc = (uint16_t)(((crc & 0x8000u) != 0u) ? ((uint16_t)(crc << 1) ^ 0x1021u)
                                                 : (uint16_t)(crc << 1));
    }
    return crc;
}

static void pil_send(uint8_t type, const uint8_t *payload, uint16_t length) {
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    port_write(0xA5u);
    port_write(0x5Au);
    port_write(type);
    crc = pil_crc(crc, type);
    port_write((uint8_t)(length & 0xFFu));
    crc = pil_crc(crc, (uint8_t)(length & 0xFFu));
    port_write((uint8_t)(length >> 8));
    crc = pil_crc(crc, (uint8_t)(length >> 8));
    for (i = 0u; i < length; ++i) {
        port_write(payload[i]);
        crc = pil_crc(crc, payload[i]);
    }
    port_write((uint8_t)(crc & 0xFFu));
    port_write((uint8_t)(crc >> 8));
    port_flush();
}

static void pil_refuse(uint8_t reason) {
    uint8_t reply[5];
    memcpy(reply, &pil_last_request, 4u);
    reply[4] = reason;
    pil_send((uint8_t)'E', reply, 5u);
}

/* Wait for the two sync bytes, then read one pil_frame into `pil_frame`: its type, or 0 when the
 * pil_frame is refused (the refusal is sent). */
static uint8_t pil_receive(uint16_t *length) {
    uint16_t crc = 0xFFFFu;
    uint16_t i;
    uint16_t got;
    uint8_t type;
    int previous = -1;
    for (;;) {
        int byte = port_read();
        if (previous == 0xA5 && byte == 0x5A) {
            break;
        }
        previous = byte;
    }
    type = (uint8_t)port_read();
    pil_frame[0] = (uint8_t)port_read();
    pil_frame[1] = (uint8_t)port_read();
    *length = (uint16_t)(pil_frame[0] | (uint16_t)((uint16_t)pil_frame[1] << 8));
    crc = pil_crc(crc, type);
    crc = pil_crc(crc, pil_frame[0]);
    crc = pil_crc(crc, pil_frame[1]);
    if (*length > PIL_MAX_PAYLOAD) {
        pil_refuse(PIL_REASON_LENGTH);
        return 0u;
    }
    for (i = 0u; i < *length; ++i) {
        pil_frame[i] = (uint8_t)port_read();
        crc = pil_crc(crc, pil_frame[i]);
    }
    got = (uint16_t)port_read();
    got = (uint16_t)(got | (uint16_t)((uint16_t)port_read() << 8));
    if (got != crc) {
        pil_refuse(PIL_REASON_CHECKSUM);
        return 0u;
    }
    return type;
}

#if PIL_STACK_PAINT > 0
#define PIL_PATTERN 0xC5u
/* Paint the PIL_STACK_PAINT bytes below the caller's pil_frame, call the step there, and count
 * the painted bytes it changed: the stack the step and every routine it calls used. */
static volatile uint8_t *pil_paint_floor;
static void __attribute__((noinline)) pil_paint(void) {
    volatile uint8_t mark = 0u;
    uintptr_t here = (uintptr_t)&mark;
    volatile uint8_t *p = (volatile uint8_t *)(here - (uintptr_t)PIL_STACK_PAINT);
    pil_paint_floor = p;
    while ((uintptr_t)p < here - 32u) {
        *p = PIL_PATTERN;
        ++p;
    }
}
static uint16_t __attribute__((noinline)) pil_painted(volatile uint8_t *top) {
    volatile uint8_t *p = pil_paint_floor;
    while (p < top && *p == PIL_PATTERN) {
        ++p;
    }
    return (uint16_t)(top - p);
}
#endif

static void pil_stepping(uint16_t length) {
    uint8_t reply[12u + (PIL_N_U + PIL_N_C) * sizeof(PIL_REAL)];
    PIL_REAL dt;
    PIL_REAL x[PIL_N_X];
    PIL_REAL r[PIL_N_R + 1u];
    PIL_REAL u[PIL_N_U];
    uint32_t k;
    uint32_t ticks;
    uint16_t used = 0u;
    int code;
    volatile uint8_t top = 0u;
    if (length != 4u + (1u + PIL_N_X + PIL_N_R) * sizeof(PIL_REAL)) {
        pil_refuse(PIL_REASON_LENGTH);
        return;
    }
    memcpy(&k, pil_frame, 4u);
    memcpy(&dt, pil_frame + 4u, sizeof(PIL_REAL));
    memcpy(x, pil_frame + 4u + sizeof(PIL_REAL), PIL_N_X * sizeof(PIL_REAL));
    memcpy(r, pil_frame + 4u + (1u + PIL_N_X) * sizeof(PIL_REAL), PIL_N_R * sizeof(PIL_REAL));
    pil_last_request = k;
#if PIL_STACK_PAINT > 0
    pil_paint();
#endif
    timer_start();
    code = PIL_STEP_CALL(&pil_parameters, &pil_memory, x, r, dt, u);
    ticks = timer_stop();
#if PIL_STACK_PAINT > 0
    used = pil_painted(&top);
#endif
    (void)top;
    (void)dt;
    memcpy(reply, &k, 4u);
    memcpy(reply + 4u, &ticks, 4u);
    memcpy(reply + 8u, &used, 2u);
    reply[10] = (uint8_t)code;
    reply[11] = 0u;
    memcpy(reply + 12u, u, PIL_N_U * sizeof(PIL_REAL));
#if PIL_HAS_STATE
    memcpy(reply + 12u + PIL_N_U * sizeof(PIL_REAL), &pil_memory, PIL_N_C * sizeof(PIL_REAL));
#endif
    pil_send((uint8_t)'S', reply, (uint16_t)sizeof(reply));
}

static void pil_starting(uint16_t length) {
    PIL_REAL x[PIL_N_X];
    if (length != PIL_N_X * sizeof(PIL_REAL)) {
        pil_refuse(PIL_REASON_LENGTH);
        return;
    }
    memcpy(x, pil_frame, sizeof(x));
    (void)x;
#if PIL_HAS_STATE
    PIL_START_STATE(&pil_memory, x);
    pil_send((uint8_t)'I', (const uint8_t *)&pil_memory, (uint16_t)(PIL_N_C * sizeof(PIL_REAL)));
#else
    pil_send((uint8_t)'I', pil_frame, 0u);
#endif
}

static void pil_greeting(void) {
    uint8_t reply[10];
    uint32_t overhead;
    timer_start();
    overhead = timer_stop();
    reply[0] = (uint8_t)sizeof(PIL_REAL);
    reply[1] = (uint8_t)PIL_N_X;
    reply[2] = (uint8_t)PIL_N_R;
    reply[3] = (uint8_t)PIL_N_U;
    reply[4] = (uint8_t)PIL_N_C;
    reply[5] = (uint8_t)PIL_VERSION;
    memcpy(reply + 6u, &overhead, 4u);
    pil_send((uint8_t)'H', reply, 10u);
}

int main(void) {
    port_init();
    PIL_DEFAULT_PARAMS(&pil_parameters);
    for (;;) {
        uint16_t length = 0u;
        uint8_t type = pil_receive(&length);
        if (type == (uint8_t)'S') {
            pil_stepping(length);
        } else if (type == (uint8_t)'I') {
            pil_starting(length);
        } else if (type == (uint8_t)'H') {
            pil_greeting();
        } else if (type != 0u) {
            pil_refuse(PIL_REASON_TYPE);
        }
    }
}
