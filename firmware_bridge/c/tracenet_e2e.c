#include "tracenet_e2e.h"

#define TRACENET_E2E_POLY (0x1Du)

static uint8_t crc8_update(uint8_t crc, const uint8_t *data, size_t len)
{
    size_t i;
    unsigned bit;

    for (i = 0u; i < len; i++) {
        crc = (uint8_t)(crc ^ data[i]);
        for (bit = 0u; bit < 8u; bit++) {
            unsigned shifted = (unsigned)crc << 1;

            crc = (uint8_t)((crc & 0x80u) ? (shifted ^ TRACENET_E2E_POLY) : shifted);
        }
    }
    return crc;
}

uint8_t tracenet_crc8_sae_j1850(const uint8_t *data, size_t len)
{
    return (uint8_t)(crc8_update(0xFFu, data, len) ^ 0xFFu);
}

uint8_t tracenet_e2e_crc(uint16_t data_id, const uint8_t *data, size_t len)
{
    /* Profile 1 chains Crc_CalculateCRC8 from start value 0xFF and XORs the result with 0xFF,
       which cancels the library's init/final XOR: a plain register starting at 0. */
    uint8_t id[2];
    uint8_t crc;

    id[0] = (uint8_t)(data_id & 0xFFu);
    id[1] = (uint8_t)(data_id >> 8);
    crc = crc8_update(0x00u, id, 2u);
    if (len > 1u) {
        crc = crc8_update(crc, &data[1], len - 1u);
    }
    return crc;
}

bool tracenet_e2e_protect(uint16_t data_id, uint8_t *data, size_t len, uint8_t counter)
{
    if (len < 2u || counter > TRACENET_E2E_COUNTER_MAX) {
        return false;
    }
    data[1] = (uint8_t)((data[1] & 0xF0u) | counter);
    data[0] = tracenet_e2e_crc(data_id, data, len);
    return true;
}

void tracenet_e2e_state_init(tracenet_e2e_state_t *state)
{
    state->have_counter = false;
    state->last_counter = 0u;
    state->have_prev_ok = false;
    state->prev_ok_counter = 0u;
    state->last_ok_counter = 0u;
    state->have_ok = false;
    state->last_ok_ms = 0u;
    state->sync_pending = false;
    state->timed_out = false;
    state->outages = 0u;
}

tracenet_rx_status_t tracenet_e2e_check_sequence(tracenet_e2e_state_t *state, uint8_t counter,
                                                 uint32_t now_ms, uint32_t timeout_ms,
                                                 uint8_t max_delta_counter)
{
    tracenet_rx_status_t status = TRACENET_RX_OK;
    /* After an outage any counter starts over, except the last accepted one: a frame repeated
       verbatim must never pass as new (it would refresh the fail-safe every timeout_ms). */
    uint32_t elapsed = (uint32_t)(now_ms - state->last_ok_ms);
    /* A frame stamped before the last accepted one (an interrupt's stamp against the loop's
       clock, two FIFOs drained in priority order) wraps elapsed to >= 2^31: no outage, as the
       fail-safe reads it, or a stale frame would skip the counter check. */
    bool outage = state->have_ok
        && (state->timed_out || (elapsed >= timeout_ms && elapsed < 0x80000000u));

    if (outage && !state->timed_out) {
        state->timed_out = true; /* seen here first: latched (and counted) even if this frame is rejected */
        state->outages++;
    }

    if (state->have_counter) {
        uint8_t delta = (uint8_t)((counter + (TRACENET_E2E_COUNTER_MAX + 1u) - state->last_counter)
                                  % (TRACENET_E2E_COUNTER_MAX + 1u));
        if (delta == 0u || (outage && (counter == state->last_ok_counter
                                       || (state->have_prev_ok && counter == state->prev_ok_counter)))) {
            return TRACENET_RX_COUNTER_REPEATED;
        }
        if (!outage) {
            if (delta > max_delta_counter) {
                state->last_counter = counter; /* resynchronise on it */
                state->sync_pending = true;
                return TRACENET_RX_COUNTER_OUT_OF_ORDER;
            }
            if (state->sync_pending) {
                /* in step with the frame that was out of order: one more frame before trusting
                   the sequence, so a sender stuck on two frames in turn never passes */
                state->last_counter = counter;
                state->sync_pending = false;
                return TRACENET_RX_COUNTER_SYNC;
            }
            if (delta > 1u) {
                status = TRACENET_RX_COUNTER_SKIPPED;
            }
        }
    }
    state->sync_pending = false;
    state->timed_out = false;
    state->have_counter = true;
    state->last_counter = counter;
    if (state->have_ok) {
        state->have_prev_ok = true;
        state->prev_ok_counter = state->last_ok_counter;
    }
    state->last_ok_counter = counter;
    state->have_ok = true;
    state->last_ok_ms = now_ms;
    return status;
}

bool tracenet_rx_status_accepted(tracenet_rx_status_t status)
{
    return status == TRACENET_RX_OK || status == TRACENET_RX_COUNTER_SKIPPED;
}

const char *tracenet_rx_status_name(tracenet_rx_status_t status)
{
    static const char *const names[TRACENET_RX_STATUS_COUNT] = {
        "ok", "counter_skipped", "error_frame", "remote_frame", "unknown_id", "bad_length",
        "bad_crc", "bad_counter", "out_of_range", "counter_repeated", "counter_out_of_order",
        "counter_sync"
    };
    return ((unsigned)status < (unsigned)TRACENET_RX_STATUS_COUNT) ? names[status] : "invalid";
}
