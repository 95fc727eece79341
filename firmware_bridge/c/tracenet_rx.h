/*
 * tracenet_rx: validate one received CAN frame against the TraceNet protocol table.
 *
 * Checks in order: error/remote frame, unknown (or extended) ID, length, E2E CRC, counter 15,
 * signal ranges (cantools' generated *_is_in_range), counter sequence. Same order and verdicts
 * as the Python firmware_bridge.receiver.Receiver.
 */
#ifndef TRACENET_RX_H
#define TRACENET_RX_H

#include "tracenet_e2e.h"
#include "tracenet_protocol.h"

#define TRACENET_RX_FLAG_EXTENDED (1u)
#define TRACENET_RX_FLAG_REMOTE (2u)
#define TRACENET_RX_FLAG_ERROR (4u)

typedef struct {
    tracenet_e2e_state_t e2e[TRACENET_PROTOCOL_MESSAGES];
    uint32_t counts[TRACENET_RX_STATUS_COUNT]; /* frames per verdict */
    bool started;      /* start_ms: the receiver's first use (a frame or a tick), from which a */
    uint32_t start_ms; /* message never received times out, as in Python */
} tracenet_rx_t;

void tracenet_rx_init(tracenet_rx_t *rx);

/* Validate a frame; *index_out is its protocol table index (-1 when the ID is not ours). */
tracenet_rx_status_t tracenet_rx_frame(tracenet_rx_t *rx, uint32_t frame_id, uint8_t flags,
                                       const uint8_t *data, size_t len, uint32_t now_ms,
                                       int *index_out);

/* Latch the timeout of every message with no accepted frame for its RxTimeoutMs (a message never
   received: since the receiver's first use), as Python's Receiver.check_timeouts.  An elapsed
   time of 2^31 ms or more is a stamp before that frame, no time at all.  Returns the number of
   outages this call declared (Python: their names); one that a frame saw first is latched and
   counted there instead.  Every outage, whoever saw it first, is counted once in the message's
   e2e[i].outages (Python: its "timeouts").  Call it every loop tick, and never 2^31 - 1000 ms or more
   apart (24.8 days less a second): the latch is what keeps an outage an outage across the
   49.7-day uint32 wrap, and a longer gap can step over the window [timeout, 2^31) it latches in. */
unsigned tracenet_rx_check_timeouts(tracenet_rx_t *rx, uint32_t now_ms);

/* True when message `index` had an accepted frame within its timeout and no outage is latched
   since.  Without tracenet_rx_check_timeouts in the loop the uint32 millisecond difference wraps:
   after 2^32 ms (49.7 days) with no accepted frame it would read fresh again for one timeout. */
bool tracenet_rx_is_fresh(const tracenet_rx_t *rx, int index, uint32_t now_ms);

#endif
