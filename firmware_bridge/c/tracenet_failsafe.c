#include "tracenet_failsafe.h"

void tracenet_failsafe_init(tracenet_failsafe_t *fs)
{
    fs->have_command = false;
    fs->command_expired = false;
    fs->last_valid_ms = 0u;
    fs->direction = TRACENET_DRIVE_STOP;
    fs->heartbeat_fault = false;
}

void tracenet_failsafe_on_turn_command(tracenet_failsafe_t *fs, uint32_t now_ms, uint8_t direction,
                                       bool valid)
{
    /* An invalid command does not refresh the timer: the last valid one runs out after 200 ms. */
    if (valid) {
        fs->have_command = true;
        fs->command_expired = false;
        fs->last_valid_ms = now_ms;
        fs->direction = direction;
    }
}

void tracenet_failsafe_on_heartbeat(tracenet_failsafe_t *fs, uint8_t state)
{
    fs->heartbeat_fault = (state == TRACENET_HEARTBEAT_FAULT_STATE);
}

uint8_t tracenet_failsafe_decide(tracenet_failsafe_t *fs, uint32_t now_ms,
                                 tracenet_reason_t *reason_out)
{
    tracenet_reason_t reason;
    uint8_t drive = TRACENET_DRIVE_STOP;

    /* Latch the timeout before anything else (also under a heartbeat fault): the unsigned
       difference wraps after 2^32 ms and would make a long-expired command fresh again.  An
       elapsed time past 2^31 ms is a tick stamped before the command (an interrupt that stamped
       the frame after the loop read its clock), not an old command: not expired, as in Python. */
    uint32_t elapsed = (uint32_t)(now_ms - fs->last_valid_ms);
    if (fs->have_command && elapsed >= TRACENET_FAILSAFE_COMMAND_TIMEOUT_MS && elapsed < 0x80000000u) {
        fs->command_expired = true;
    }
    if (fs->heartbeat_fault) {
        reason = TRACENET_REASON_HEARTBEAT_FAULT;
    } else if (!fs->have_command) {
        reason = TRACENET_REASON_NO_COMMAND;
    } else if (fs->command_expired) {
        reason = TRACENET_REASON_COMMAND_TIMEOUT;
    } else if (fs->direction == TRACENET_DRIVE_STOP) {
        reason = TRACENET_REASON_COMMANDED_STOP;
    } else {
        reason = TRACENET_REASON_COMMAND;
        drive = fs->direction;
    }
    if (reason_out != NULL) {
        *reason_out = reason;
    }
    return drive;
}

const char *tracenet_failsafe_reason_name(tracenet_reason_t reason)
{
    static const char *const names[TRACENET_REASON_COUNT] = {
        "command", "heartbeat_fault", "no_command", "command_timeout", "commanded_stop"
    };
    return ((unsigned)reason < (unsigned)TRACENET_REASON_COUNT) ? names[reason] : "invalid";
}
