/*
 * tracenet_e2e: E2E protection in the manner of AUTOSAR E2E profile 1, for TraceNet frames.
 *
 * Every 8-byte frame: byte 0 = CRC-8 (SAE J1850 polynomial 0x1D) over the message's data ID
 * (low byte, then high byte) and bytes 1..7; byte 1 bits 0..3 = rolling counter 0..14.
 * The Python twin is firmware_bridge/e2e.py + firmware_bridge/receiver.py; both must reject the
 * same frames (tests/test_firmware_c.py checks it).
 */
#ifndef TRACENET_E2E_H
#define TRACENET_E2E_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define TRACENET_E2E_COUNTER_MAX (14u)

/* Receive verdicts, in the order the checks run. The first two accept the frame. */
typedef enum {
    TRACENET_RX_OK = 0,
    TRACENET_RX_COUNTER_SKIPPED,
    TRACENET_RX_ERROR_FRAME,
    TRACENET_RX_REMOTE_FRAME,
    TRACENET_RX_UNKNOWN_ID,
    TRACENET_RX_BAD_LENGTH,
    TRACENET_RX_BAD_CRC,
    TRACENET_RX_BAD_COUNTER,
    TRACENET_RX_OUT_OF_RANGE,
    TRACENET_RX_COUNTER_REPEATED,
    TRACENET_RX_COUNTER_OUT_OF_ORDER,
    TRACENET_RX_COUNTER_SYNC,
    TRACENET_RX_STATUS_COUNT
} tracenet_rx_status_t;

/* Per-message counter state on the receiving side. */
typedef struct {
    bool have_counter;     /* false: the next frame is accepted with any counter */
    uint8_t last_counter;
    bool have_prev_ok;     /* prev_ok_counter: the accepted frame's counter before the last one */
    uint8_t prev_ok_counter;
    uint8_t last_ok_counter;
    bool have_ok;
    uint32_t last_ok_ms;   /* when the last frame was accepted */
    bool sync_pending;     /* after COUNTER_OUT_OF_ORDER: the next in-step frame only resynchronises */
    bool timed_out;        /* an outage latched (tracenet_rx_check_timeouts, or seen by the sequence
                              check), cleared by an accepted frame */
    uint32_t outages;      /* outages so far, each counted once, when it was latched */
} tracenet_e2e_state_t;

/* AUTOSAR Crc_CalculateCRC8: init 0xFF, final XOR 0xFF; check value of "123456789" is 0x4B. */
uint8_t tracenet_crc8_sae_j1850(const uint8_t *data, size_t len);

/* Profile 1 (DATAID_BOTH) CRC of a frame: data ID, then data[1..len); data[0] is the CRC. */
uint8_t tracenet_e2e_crc(uint16_t data_id, const uint8_t *data, size_t len);

/* Write the counter into data[1] (low nibble) and then the CRC into data[0]; false, and data
   untouched, for a counter above TRACENET_E2E_COUNTER_MAX (15 is never sent: receivers reject
   it as bad_counter) or a frame shorter than 2 bytes. Count 0..14 and round again:
   (c + 1) % 15, not a 4-bit wrap. */
bool tracenet_e2e_protect(uint16_t data_id, uint8_t *data, size_t len, uint8_t counter);

void tracenet_e2e_state_init(tracenet_e2e_state_t *state);

/*
 * Counter sequence check of a frame whose CRC and contents already passed. Accepted
 * frames (OK, COUNTER_SKIPPED) update the state; COUNTER_OUT_OF_ORDER resynchronises on
 * the received counter, and the frame after it is COUNTER_SYNC (rejected, resynchronising
 * again; profile 1's SyncCounter of 1), so two frames repeated in turn never pass;
 * COUNTER_REPEATED changes nothing. After timeout_ms without an accepted frame any counter
 * but the last one and those of the last two accepted frames is accepted again (so neither a
 * frame repeated verbatim nor two in turn pass after the outage they cause); a frame stamped before the
 * last accepted one (elapsed >= 2^31 ms) is no outage, unless one is latched (state->timed_out).
 */
tracenet_rx_status_t tracenet_e2e_check_sequence(tracenet_e2e_state_t *state, uint8_t counter,
                                                 uint32_t now_ms, uint32_t timeout_ms,
                                                 uint8_t max_delta_counter);

bool tracenet_rx_status_accepted(tracenet_rx_status_t status);

/* "ok", "counter_skipped", "bad_crc", ...: the same names as the Python Receiver's kinds. */
const char *tracenet_rx_status_name(tracenet_rx_status_t status);

#endif
