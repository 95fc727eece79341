/*
 * tracenet_failsafe: the drive controller's stop rule.
 *
 * Stop when no valid turn command (accepted by tracenet_rx and Valid = 1) arrived for
 * TRACENET_FAILSAFE_COMMAND_TIMEOUT_MS (200 ms, the TurnCommand RxTimeoutMs of the DBC), or
 * when the last accepted heartbeat reported state fault (latched until a heartbeat with
 * another state is accepted). Python twin: firmware_bridge/failsafe.py.
 */
#ifndef TRACENET_FAILSAFE_H
#define TRACENET_FAILSAFE_H

#include <stdbool.h>
#include <stdint.h>

#include "tracenet_protocol.h"

#define TRACENET_FAILSAFE_COMMAND_TIMEOUT_MS TRACENET_TURN_COMMAND_RX_TIMEOUT_MS

/* Drive directions: the DBC's Direction codes. */
#define TRACENET_DRIVE_STRAIGHT (0u)
#define TRACENET_DRIVE_LEFT (1u)
#define TRACENET_DRIVE_RIGHT (2u)
#define TRACENET_DRIVE_STOP (3u)

#define TRACENET_HEARTBEAT_FAULT_STATE (3u)

/* Why the controller does what it does, in the order they are tested. */
typedef enum {
    TRACENET_REASON_COMMAND = 0,       /* following a fresh valid command */
    TRACENET_REASON_HEARTBEAT_FAULT,
    TRACENET_REASON_NO_COMMAND,        /* never had a valid command */
    TRACENET_REASON_COMMAND_TIMEOUT,
    TRACENET_REASON_COMMANDED_STOP,
    TRACENET_REASON_COUNT
} tracenet_reason_t;

typedef struct {
    bool have_command;
    bool command_expired;  /* latched by decide() once the command ran out: survives the uint32 wrap
                              if decide() runs at least once per 2^31 - 1000 ms (every tick) */
    uint32_t last_valid_ms;
    uint8_t direction;
    bool heartbeat_fault;
} tracenet_failsafe_t;

void tracenet_failsafe_init(tracenet_failsafe_t *fs);

/* Call for every turn command that tracenet_rx accepted. */
void tracenet_failsafe_on_turn_command(tracenet_failsafe_t *fs, uint32_t now_ms, uint8_t direction,
                                       bool valid);

/* Call for every heartbeat that tracenet_rx accepted. */
void tracenet_failsafe_on_heartbeat(tracenet_failsafe_t *fs, uint8_t state);

/* The direction to drive now (TRACENET_DRIVE_*); *reason_out (may be NULL) says why. Call it
   every control tick: it latches the command timeout, so an expired command stays expired when
   the millisecond clock wraps (2^32 ms, 49.7 days) until a new valid command arrives. */
uint8_t tracenet_failsafe_decide(tracenet_failsafe_t *fs, uint32_t now_ms,
                                 tracenet_reason_t *reason_out);

/* "command", "heartbeat_fault", ...: the same names as firmware_bridge.failsafe. */
const char *tracenet_failsafe_reason_name(tracenet_reason_t reason);

#endif
