/*
 * Test harness for the firmware C (not part of the firmware): reads lines on stdin, writes one
 * answer line per input line, so tests/test_firmware_c.py can compare C with Python.
 *
 *   tracenet_harness crc    line: HEX bytes             -> CRC-8 SAE J1850 as 2 hex digits
 *   tracenet_harness pack   line: Message values...     -> 16 hex digits (packed + E2E protected)
 *       TurnCommand direction valid distance confidence drivable counter
 *       AffordanceStraight|AffordanceLeft|AffordanceRight exists probability distance bearing counter
 *       Heartbeat state camera_lost stale_frame model_error overrun can_error rate counter
 *       NavigatorIntent direction counter
 *   tracenet_harness rx     line: NOW_MS ID_HEX FLAGS HEX|-   (a frame; flags 1 ext, 2 rtr, 4 err)
 *                           or:   T NOW_MS                   (no frame: check timeouts, decide)
 *                           -> "<verdict> <drive> <reason>" (verdict "-" for T lines)
 *   tracenet_harness rxf    as rx, -> "<verdict> <drive> <reason> <TurnCommand fresh 0|1> <outages>",
 *                           a T line's verdict "-N" (N: the outages that tick declared), <outages>
 *                           the sum of every message's outage count
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "tracenet.h"
#include "tracenet_failsafe.h"
#include "tracenet_rx.h"

static size_t parse_hex(const char *s, uint8_t *out, size_t max)
{
    size_t n = 0u;

    while (s[0] != '\0' && s[1] != '\0' && n < max) {
        char byte[3];

        byte[0] = s[0];
        byte[1] = s[1];
        byte[2] = '\0';
        out[n++] = (uint8_t)strtoul(byte, NULL, 16);
        s += 2;
    }
    return n;
}

static void print_hex(const uint8_t *data, size_t len)
{
    size_t i;

    for (i = 0u; i < len; i++) {
        printf("%02x", data[i]);
    }
    printf("\n");
}

static int pack_line(char *line)
{
    char name[64];
    uint8_t data[8];
    int consumed = 0;
    const char *rest;
    uint16_t data_id;
    unsigned counter;

    memset(data, 0, sizeof(data));
    if (sscanf(line, "%63s %n", name, &consumed) != 1) {
        return -1;
    }
    rest = line + consumed;
    if (strcmp(name, "TurnCommand") == 0) {
        struct tracenet_turn_command_t m;
        unsigned direction, valid, drivable;
        double distance, confidence;

        if (sscanf(rest, "%u %u %lf %lf %u %u", &direction, &valid, &distance, &confidence,
                   &drivable, &counter) != 6) {
            return -1;
        }
        tracenet_turn_command_init(&m);
        m.direction = tracenet_turn_command_direction_encode((double)direction);
        m.valid = tracenet_turn_command_valid_encode((double)valid);
        m.distance = tracenet_turn_command_distance_encode(distance);
        m.confidence = tracenet_turn_command_confidence_encode(confidence);
        m.drivable = tracenet_turn_command_drivable_encode((double)drivable);
        tracenet_turn_command_pack(data, &m, sizeof(data));
        data_id = TRACENET_TURN_COMMAND_E2E_DATA_ID;
    } else if (strncmp(name, "Affordance", 10) == 0) {
        /* The three affordance messages share one layout; pack with the straight one's code. */
        struct tracenet_affordance_straight_t m;
        unsigned exists;
        double probability, distance, bearing;

        if (sscanf(rest, "%u %lf %lf %lf %u", &exists, &probability, &distance, &bearing,
                   &counter) != 5) {
            return -1;
        }
        tracenet_affordance_straight_init(&m);
        m.exists = tracenet_affordance_straight_exists_encode((double)exists);
        m.probability = tracenet_affordance_straight_probability_encode(probability);
        m.distance = tracenet_affordance_straight_distance_encode(distance);
        m.bearing = tracenet_affordance_straight_bearing_encode(bearing);
        tracenet_affordance_straight_pack(data, &m, sizeof(data));
        if (strcmp(name, "AffordanceStraight") == 0) {
            data_id = TRACENET_AFFORDANCE_STRAIGHT_E2E_DATA_ID;
        } else if (strcmp(name, "AffordanceLeft") == 0) {
            data_id = TRACENET_AFFORDANCE_LEFT_E2E_DATA_ID;
        } else if (strcmp(name, "AffordanceRight") == 0) {
            data_id = TRACENET_AFFORDANCE_RIGHT_E2E_DATA_ID;
        } else {
            return -1;
        }
    } else if (strcmp(name, "Heartbeat") == 0) {
        struct tracenet_heartbeat_t m;
        unsigned state, f[5];
        double rate;

        if (sscanf(rest, "%u %u %u %u %u %u %lf %u", &state, &f[0], &f[1], &f[2], &f[3], &f[4],
                   &rate, &counter) != 8) {
            return -1;
        }
        tracenet_heartbeat_init(&m);
        m.state = tracenet_heartbeat_state_encode((double)state);
        m.fault_camera_lost = (uint8_t)f[0];
        m.fault_stale_frame = (uint8_t)f[1];
        m.fault_model_error = (uint8_t)f[2];
        m.fault_overrun = (uint8_t)f[3];
        m.fault_can_error = (uint8_t)f[4];
        m.rate = tracenet_heartbeat_rate_encode(rate);
        tracenet_heartbeat_pack(data, &m, sizeof(data));
        data_id = TRACENET_HEARTBEAT_E2E_DATA_ID;
    } else if (strcmp(name, "NavigatorIntent") == 0) {
        struct tracenet_navigator_intent_t m;
        unsigned direction;

        if (sscanf(rest, "%u %u", &direction, &counter) != 2) {
            return -1;
        }
        tracenet_navigator_intent_init(&m);
        m.direction = tracenet_navigator_intent_direction_encode((double)direction);
        tracenet_navigator_intent_pack(data, &m, sizeof(data));
        data_id = TRACENET_NAVIGATOR_INTENT_E2E_DATA_ID;
    } else {
        return -1;
    }
    if (counter > 255u || !tracenet_e2e_protect(data_id, data, sizeof(data), (uint8_t)counter)) {
        printf("refused\n");
        return 0;
    }
    print_hex(data, sizeof(data));
    return 0;
}

static int rx_line(char *line, tracenet_rx_t *rx, tracenet_failsafe_t *fs, bool with_fresh)
{
    unsigned long now_ms, frame_id;
    unsigned flags;
    char hex[64];
    const char *verdict = "-";
    char tick_verdict[16];
    tracenet_reason_t reason;
    uint8_t drive;

    if (line[0] == 'T') {
        if (sscanf(line + 1, "%lu", &now_ms) != 1) {
            return -1;
        }
        unsigned began = tracenet_rx_check_timeouts(rx, (uint32_t)now_ms);   /* the loop's tick */

        if (with_fresh) {
            snprintf(tick_verdict, sizeof(tick_verdict), "-%u", began);
            verdict = tick_verdict;
        }
    } else {
        uint8_t data[64];
        size_t len;
        int index;
        tracenet_rx_status_t status;

        if (sscanf(line, "%lu %lx %u %63s", &now_ms, &frame_id, &flags, hex) != 4) {
            return -1;
        }
        len = (hex[0] == '-') ? 0u : parse_hex(hex, data, sizeof(data));
        status = tracenet_rx_frame(rx, (uint32_t)frame_id, (uint8_t)flags, data, len,
                                   (uint32_t)now_ms, &index);
        verdict = tracenet_rx_status_name(status);
        if (tracenet_rx_status_accepted(status)) {
            if ((unsigned)index == TRACENET_TURN_COMMAND_INDEX) {
                struct tracenet_turn_command_t m;

                tracenet_turn_command_unpack(&m, data, len);
                tracenet_failsafe_on_turn_command(fs, (uint32_t)now_ms, m.direction, m.valid != 0u);
            } else if ((unsigned)index == TRACENET_HEARTBEAT_INDEX) {
                struct tracenet_heartbeat_t m;

                tracenet_heartbeat_unpack(&m, data, len);
                tracenet_failsafe_on_heartbeat(fs, m.state);
            }
        }
    }
    drive = tracenet_failsafe_decide(fs, (uint32_t)now_ms, &reason);
    if (with_fresh) {
        unsigned long outages = 0u;
        unsigned i;

        for (i = 0u; i < TRACENET_PROTOCOL_MESSAGES; i++) {
            outages += rx->e2e[i].outages;
        }
        printf("%s %u %s %d %lu\n", verdict, (unsigned)drive, tracenet_failsafe_reason_name(reason),
               tracenet_rx_is_fresh(rx, (int)TRACENET_TURN_COMMAND_INDEX, (uint32_t)now_ms) ? 1 : 0, outages);
    } else {
        printf("%s %u %s\n", verdict, (unsigned)drive, tracenet_failsafe_reason_name(reason));
    }
    return 0;
}

int main(int argc, char **argv)
{
    char line[512];
    tracenet_rx_t rx;
    tracenet_failsafe_t fs;
    const char *mode = (argc > 1) ? argv[1] : "";

    tracenet_rx_init(&rx);
    tracenet_failsafe_init(&fs);
    while (fgets(line, sizeof(line), stdin) != NULL) {
        int rc = 0;

        line[strcspn(line, "\r\n")] = '\0';
        if (strcmp(mode, "crc") == 0) {
            uint8_t data[256];
            size_t len = parse_hex(line, data, sizeof(data));

            printf("%02x\n", tracenet_crc8_sae_j1850(data, len));
        } else if (strcmp(mode, "pack") == 0) {
            rc = pack_line(line);
        } else if (strcmp(mode, "rx") == 0 || strcmp(mode, "rxf") == 0) {
            rc = rx_line(line, &rx, &fs, strcmp(mode, "rxf") == 0);
        } else {
            fprintf(stderr, "usage: %s crc|pack|rx|rxf < lines\n", argv[0]);
            return 2;
        }
        if (rc != 0) {
            printf("error\n");
        }
    }
    fflush(stdout);
    return 0;
}
