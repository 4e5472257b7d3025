/* crazympc MCU: what the start-up (mcu_startup.c) and the board files share. */
#ifndef CMPC_MCU_STARTUP_H
#define CMPC_MCU_STARTUP_H

/* The word the reset handler paints the free stack with (the harness measures the stack's depth). */
#define CMPC_PAINT 0xC0FFEE55u

#endif
