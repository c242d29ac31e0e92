/* What a processor-in-the-loop port provides to pil_main.c: a byte stream both ways (the
 * board's serial port) and a timer that counts the port's ticks. */
#ifndef PIL_PORT_H
#define PIL_PORT_H
#include <stdint.h>

void port_init(void);
int port_read(void);
void port_write(uint8_t byte);
void port_flush(void);
void timer_start(void);
uint32_t timer_stop(void);

#endif
