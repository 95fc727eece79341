"""C for the drive controller, all of it derived from firmware_bridge/tracenet.dbc.

``write_firmware_c(out_dir)`` writes:
  tracenet.h / tracenet.c                 cantools generate_c_source --use-round (pack/unpack,
                                          encode/decode, *_is_in_range per signal)
  tracenet_protocol.h / tracenet_protocol.c  the E2E table: frame ID, length, E2EDataID,
                                          RxTimeoutMs and counter tolerance per message, and a
                                          range check per message built on the generated code
  tracenet_e2e.*, tracenet_rx.*, tracenet_failsafe.*   hand-written (firmware_bridge/c/)

--use-round matters: without it the generated encoders truncate where cantools' Python
rounds, and C and Python pack different bytes for about 7 % of 0.01 m distances.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from .protocol import DBC_PATH, database, specs

HAND_WRITTEN_DIR = Path(__file__).with_name("c")
HAND_WRITTEN = ("tracenet_e2e.h", "tracenet_e2e.c", "tracenet_rx.h", "tracenet_rx.c",
                "tracenet_failsafe.h", "tracenet_failsafe.c")
DATABASE_NAME = "tracenet"


def _snake(name: str) -> str:
    from cantools.database.can.c_source import camel_to_snake_case

    return camel_to_snake_case(name)


def generate_cantools_c() -> tuple[str, str]:
    """(tracenet.h, tracenet.c) text from cantools' C generator, rounding like Python."""
    from cantools.database.can.c_source import generate

    header, source, _fuzzer, _mk = generate(
        database(), DATABASE_NAME, f"{DATABASE_NAME}.h", f"{DATABASE_NAME}.c", f"{DATABASE_NAME}_fuzzer.c",
        floating_point_numbers=True, bit_fields=False, use_float=False, node_name=None, use_round=True)
    return header, source


def generate_protocol_c() -> tuple[str, str]:
    """(tracenet_protocol.h, tracenet_protocol.c): the E2E/timeout table for tracenet_rx.c."""
    db = database()
    ss = list(specs().values())
    h = [
        f"/* Generated from {DBC_PATH.name} by firmware_bridge.c_codegen. Do not edit. */",
        "#ifndef TRACENET_PROTOCOL_H", "#define TRACENET_PROTOCOL_H", "",
        "#include <stdbool.h>", "#include <stddef.h>", "#include <stdint.h>", "",
        f"#define TRACENET_PROTOCOL_MESSAGES ({len(ss)}u)", "",
    ]
    for i, s in enumerate(ss):
        up = _snake(s.name).upper()
        h += [f"#define TRACENET_{up}_INDEX ({i}u)",
              f"#define TRACENET_{up}_E2E_DATA_ID (0x{s.data_id:04X}u)",
              f"#define TRACENET_{up}_RX_TIMEOUT_MS ({s.timeout_ms}u)",
              f"#define TRACENET_{up}_MAX_DELTA_COUNTER ({s.max_delta_counter}u)", ""]
    h += [
        "typedef struct {",
        "    uint32_t frame_id;",
        "    uint8_t length;",
        "    uint16_t data_id;            /* E2EDataID, folded into the CRC */",
        "    uint32_t timeout_ms;         /* RxTimeoutMs */",
        "    uint8_t max_delta_counter;   /* largest counter step still accepted */",
        "    const char *name;",
        "    bool (*in_range)(const uint8_t *data, size_t len);  /* every signal within [min|max] */",
        "} tracenet_protocol_message_t;", "",
        "extern const tracenet_protocol_message_t tracenet_protocol_messages[TRACENET_PROTOCOL_MESSAGES];", "",
        "/* Table index of an 11-bit frame ID, or -1. */",
        "int tracenet_protocol_find(uint32_t frame_id);", "",
        "#endif", "",
    ]
    c = [f"/* Generated from {DBC_PATH.name} by firmware_bridge.c_codegen. Do not edit. */",
         '#include "tracenet_protocol.h"', '#include "tracenet.h"', ""]
    for s in ss:
        m = db.get_message_by_name(s.name)
        sn = _snake(s.name)
        checks = [f"tracenet_{sn}_{_snake(sig.name)}_is_in_range(msg.{_snake(sig.name)})"
                  for sig in m.signals if sig.name not in ("Crc", "Counter")]
        c += [f"static bool {sn}_in_range(const uint8_t *data, size_t len)", "{",
              f"    struct tracenet_{sn}_t msg;", "",
              f"    if (tracenet_{sn}_unpack(&msg, data, len) != 0) {{", "        return false;", "    }",
              "    return " + ("\n        && ".join(checks) if checks else "true") + ";", "}", ""]
    c += ["const tracenet_protocol_message_t tracenet_protocol_messages[TRACENET_PROTOCOL_MESSAGES] = {"]
    for s in ss:
        c.append(f"    {{0x{s.frame_id:03X}u, {s.length}u, 0x{s.data_id:04X}u, {s.timeout_ms}u, "
                 f"{s.max_delta_counter}u, \"{s.name}\", {_snake(s.name)}_in_range}},")
    c += ["};", "",
          "int tracenet_protocol_find(uint32_t frame_id)", "{", "    unsigned i;", "",
          "    for (i = 0u; i < TRACENET_PROTOCOL_MESSAGES; i++) {",
          "        if (tracenet_protocol_messages[i].frame_id == frame_id) {",
          "            return (int)i;", "        }", "    }", "    return -1;", "}", ""]
    return "\n".join(h), "\n".join(c)


def _write_atomic(path: Path, text: str):
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def write_firmware_c(out_dir, echo=None) -> list[Path]:
    """Write the firmware C sources into ``out_dir`` (created); returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header, source = generate_cantools_c()
    proto_h, proto_c = generate_protocol_c()
    texts = {f"{DATABASE_NAME}.h": header, f"{DATABASE_NAME}.c": source,
             "tracenet_protocol.h": proto_h, "tracenet_protocol.c": proto_c}
    written = []
    for name, text in texts.items():
        _write_atomic(out / name, text)
        written.append(out / name)
        if echo:
            echo(f"generated {out / name}")
    for name in HAND_WRITTEN:
        tmp = out / f".{name}.tmp"
        shutil.copyfile(HAND_WRITTEN_DIR / name, tmp)
        os.replace(tmp, out / name)
        written.append(out / name)
        if echo:
            echo(f"copied    {out / name}")
    return written
