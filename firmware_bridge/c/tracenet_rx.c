#include "tracenet_rx.h"

void tracenet_rx_init(tracenet_rx_t *rx)
{
    unsigned i;

    for (i = 0u; i < TRACENET_PROTOCOL_MESSAGES; i++) {
        tracenet_e2e_state_init(&rx->e2e[i]);
    }
    for (i = 0u; i < (unsigned)TRACENET_RX_STATUS_COUNT; i++) {
        rx->counts[i] = 0u;
    }
    rx->started = false;
    rx->start_ms = 0u;
}

static void note_first_use(tracenet_rx_t *rx, uint32_t now_ms)
{
    if (!rx->started) {
        rx->started = true;
        rx->start_ms = now_ms;
    }
}

static tracenet_rx_status_t check(tracenet_rx_t *rx, uint32_t frame_id, uint8_t flags,
                                  const uint8_t *data, size_t len, uint32_t now_ms, int *index_out)
{
    const tracenet_protocol_message_t *m;
    int index;
    uint8_t counter;

    *index_out = -1;
    if (flags & TRACENET_RX_FLAG_ERROR) {
        return TRACENET_RX_ERROR_FRAME;
    }
    if (flags & TRACENET_RX_FLAG_REMOTE) {
        return TRACENET_RX_REMOTE_FRAME;
    }
    index = (flags & TRACENET_RX_FLAG_EXTENDED) ? -1 : tracenet_protocol_find(frame_id);
    if (index < 0) {
        return TRACENET_RX_UNKNOWN_ID;
    }
    *index_out = index;
    m = &tracenet_protocol_messages[index];
    if (len != m->length) {
        return TRACENET_RX_BAD_LENGTH;
    }
    if (tracenet_e2e_crc(m->data_id, data, len) != data[0]) {
        return TRACENET_RX_BAD_CRC;
    }
    counter = (uint8_t)(data[1] & 0x0Fu);
    if (counter > TRACENET_E2E_COUNTER_MAX) {
        return TRACENET_RX_BAD_COUNTER;
    }
    if (!m->in_range(data, len)) {
        return TRACENET_RX_OUT_OF_RANGE;
    }
    return tracenet_e2e_check_sequence(&rx->e2e[index], counter, now_ms, m->timeout_ms,
                                       m->max_delta_counter);
}

tracenet_rx_status_t tracenet_rx_frame(tracenet_rx_t *rx, uint32_t frame_id, uint8_t flags,
                                       const uint8_t *data, size_t len, uint32_t now_ms,
                                       int *index_out)
{
    tracenet_rx_status_t status;

    note_first_use(rx, now_ms);
    status = check(rx, frame_id, flags, data, len, now_ms, index_out);
    rx->counts[status]++;
    return status;
}

unsigned tracenet_rx_check_timeouts(tracenet_rx_t *rx, uint32_t now_ms)
{
    unsigned i;
    unsigned began = 0u;

    note_first_use(rx, now_ms);
    for (i = 0u; i < TRACENET_PROTOCOL_MESSAGES; i++) {
        tracenet_e2e_state_t *s = &rx->e2e[i];
        uint32_t elapsed = (uint32_t)(now_ms - (s->have_ok ? s->last_ok_ms : rx->start_ms));

        if (!s->timed_out && elapsed >= tracenet_protocol_messages[i].timeout_ms && elapsed < 0x80000000u) {
            s->timed_out = true;
            s->outages++;
            began++;
        }
    }
    return began;
}

bool tracenet_rx_is_fresh(const tracenet_rx_t *rx, int index, uint32_t now_ms)
{
    const tracenet_e2e_state_t *s;

    if (index < 0 || (unsigned)index >= TRACENET_PROTOCOL_MESSAGES) {
        return false;
    }
    s = &rx->e2e[index];
    return s->have_ok && !s->timed_out
        && (uint32_t)(now_ms - s->last_ok_ms) < tracenet_protocol_messages[index].timeout_ms;
}
