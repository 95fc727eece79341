"""Bench: the CAN Receiver on >= 100,000 random frames, against raw cantools decoding.

    .venv/bin/python bench/bench_can_receiver.py [--frames 100000] [--seed 0]

Half the frames are genuine protected frames in sequence (with some lost ones), the rest are
garbage: flipped bits, replays, wrong lengths, random IDs and bytes. Rows (same frames, same run):
  cantools decode (baseline)  db.decode_message() per frame, no checks, errors caught
  Receiver.feed (all checks)  length, E2E CRC, counter, ranges, timeouts, parsed dataclass
  frames.turn_command (pack)  building + protecting one turn command (the runtime's per-frame cost)
  C tracenet_rx (harness)     the firmware C through its text harness (includes hex parsing), if gcc
Prints a markdown table for docs/benchmarks.md.
"""
from __future__ import annotations

import argparse
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402

from firmware_bridge import c_codegen, frames, protocol  # noqa: E402
from firmware_bridge.receiver import Receiver  # noqa: E402


def machine() -> str:
    from tracenet.machine import describe

    return describe(load=False)


def random_frames(n: int, seed: int) -> list[tuple[int, can.Message]]:
    rng = random.Random(seed)
    names = list(protocol.specs())
    ids = [s.frame_id for s in protocol.specs().values()]
    counters = dict.fromkeys(names, 0)
    out, t, recent = [], 0, []
    for _ in range(n):
        t += rng.choice((0, 2, 5, 10, 40))
        name = rng.choice(names)
        c = counters[name]
        counters[name] = (c + 1 + (rng.random() < 0.02)) % 15
        if name == "TurnCommand":
            msg = frames.turn_command(rng.choice(protocol.DIRECTIONS), rng.uniform(0, 30), rng.random(),
                                      rng.randint(0, 7), True, c)
        elif name.startswith("Affordance"):
            msg = frames.affordance(name[10:].lower(), True, rng.random(), rng.uniform(0, 30),
                                    rng.uniform(-90, 90), c)
        elif name == "Heartbeat":
            msg = frames.heartbeat("running", [], 25.0, c)
        else:
            msg = frames.navigator_intent("left", c)
        r = rng.random()
        if r < 0.5:
            pass
        elif r < 0.65:
            data = bytearray(msg.data)
            bit = rng.randrange(64)
            data[bit // 8] ^= 1 << (bit % 8)
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
        elif r < 0.75 and recent:
            msg = rng.choice(recent)
        elif r < 0.85:
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data)[:rng.randint(0, 7)],
                              is_extended_id=False)
        else:
            msg = can.Message(arbitration_id=rng.choice(ids + [rng.randint(0, 0x7FF)]),
                              data=rng.randbytes(rng.randint(0, 8)), is_extended_id=False)
        recent = (recent + [msg])[-32:]
        out.append((t, msg))
    return out


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.frames < 1:
        ap.error("--frames must be positive")

    print(f"generating {args.frames} frames ...", flush=True)
    stream = random_frames(args.frames, args.seed)
    db = protocol.database()
    rows = []

    def baseline():
        for _, msg in stream:
            try:
                db.decode_message(msg.arbitration_id, msg.data)
            except Exception:  # noqa: BLE001 - the baseline just skips what does not decode
                pass
    rows.append(("cantools decode_message, no checks (baseline)", len(stream), timed(baseline)))

    rx = Receiver()

    def receiver():
        for now_ms, msg in stream:
            rx.feed_at_ms(msg, now_ms)
    rows.append(("Receiver.feed_at_ms, all checks", len(stream), timed(receiver)))
    kinds = Counter({k: v for k, v in rx.counts.items() if v})
    assert rx.frames == len(stream) and kinds["malformed"] == 0

    n_pack = min(20_000, args.frames)
    rows.append(("frames.turn_command, build + protect", n_pack,
                 timed(lambda: [frames.turn_command("left", 3.2, 0.9, 3, True, i % 15) for i in range(n_pack)])))

    gcc = shutil.which("gcc")
    if gcc:
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "src"
            c_codegen.write_firmware_c(src)
            exe = Path(tmp) / "harness"
            subprocess.run([gcc, "-std=c99", "-O2", "-I", str(src), "-o", str(exe),
                            str(c_codegen.HAND_WRITTEN_DIR / "harness" / "tracenet_harness.c"),
                            *map(str, src.glob("*.c")), "-lm"], check=True)
            text = "".join(f"{t} {m.arbitration_id:x} 0 {bytes(m.data).hex() or '-'}\n" for t, m in stream)
            t0 = time.perf_counter()
            out = subprocess.run([str(exe), "rx"], input=text, capture_output=True, text=True, check=True).stdout
            dt = time.perf_counter() - t0
            c_kinds = Counter(line.split()[0] for line in out.splitlines())
            same = all(c_kinds[k] == kinds[k] for k in c_kinds)
            rows.append((f"C tracenet_rx via text harness, -O2 (same verdicts as Python: {same})", len(stream), dt))

    print(f"\nmachine: {machine()}\n")
    print("| command | frames | seconds | frames/s | us/frame |")
    print("|---|---:|---:|---:|---:|")
    for name, n, dt in rows:
        print(f"| {name} | {n:,} | {dt:.3f} | {n / dt:,.0f} | {dt / n * 1e6:.2f} |")
    print("\nreceiver verdicts: " + ", ".join(f"{k} {v}" for k, v in sorted(kinds.items(), key=lambda kv: -kv[1])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
