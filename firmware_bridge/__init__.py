"""firmware_bridge: the CAN protocol between the TraceNet runtime and the drive controller.

One definition: firmware_bridge/tracenet.dbc (docs/can-protocol.md explains it). No torch here.

Names (firmware_bridge.protocol): DIRECTIONS = ("straight", "left", "right", "stop"),
STATES = ("starting", "running", "degraded", "fault"), FAULTS = ("camera_lost", "stale_frame",
"model_error", "overrun", "can_error"), DRIVABLE_BITS = {"straight": 1, "left": 2, "right": 4}.

Frames (firmware_bridge.frames), each returning a protected can.Message:
    turn_command(direction, distance_m, confidence, drivable, valid, counter)
    affordance(direction, exists, probability, distance_m, bearing_deg, counter)
    affordances({"left": {"exists":, "probability":, "distance_m":, "bearing_deg":}, ...}, counters)
    heartbeat(state, faults, rate_hz, counter)       # faults: names from FAULTS
    navigator_intent(direction, counter)
    parse(msg) / parse_turn_command / parse_affordance / parse_heartbeat / parse_navigator_intent
        -> TurnCommand / Affordance / Heartbeat / NavigatorIntent dataclasses (no E2E checks)

Sending (firmware_bridge.transmitter; never raises on bus errors, returns False and counts):
    tx = Transmitter(bus)
    tx.send_turn_command(direction, distance_m, confidence, drivable, valid=True) -> bool
    tx.send_affordances(branches) -> bool
    tx.send_heartbeat(state, faults=(), rate_hz=0.0) -> bool
    tx.send_navigator_intent(direction) -> bool
    tx.counts / tx.errors / tx.last_error

Receiving (firmware_bridge.receiver; never raises on garbage):
    rx = Receiver(messages=CONTROLLER_TX)        # the runtime listens to NavigatorIntent
    result = rx.feed(msg)                        # RxResult(kind, name, value); result.ok
    rx.check_timeouts() -> names that just timed out;  rx.latest(name) -> last accepted value
    rx.counts (kind -> n), rx.summary() -> dict for JSON
    kinds: ok, counter_skipped (both accepted); error_frame, remote_frame, unknown_id,
    bad_length, bad_crc, bad_counter, out_of_range, counter_repeated, counter_out_of_order

Buses (firmware_bridge.bus, firmware_bridge.remote):
    open_bus(**kwargs)   # can.Bus(...) honouring python-can config files and CAN_INTERFACE/CAN_CHANNEL
    vcan_available("vcan0") -> (bool, reason)
    LoopbackBridge(...) / spawn_loopback_bridge(...)   # python-can-remote on 127.0.0.1 only

Drive controller (firmware_bridge.controller; `tracenet controller-sim` wraps it):
    DriveController(bus, intent="straight").poll() / .run(duration_s) / .action / .summary()
    FailSafe (firmware_bridge.failsafe): no valid turn command for 200 ms, or heartbeat fault -> stop

C for the firmware (firmware_bridge.c_codegen; `tracenet firmware-c --out DIR`):
    write_firmware_c(out_dir) -> list of written paths
"""
from .protocol import (BRANCHES, CONTROLLER_TX, DIRECTIONS, DRIVABLE_BITS, FAULTS, RUNTIME_TX, STATES, DBC_PATH,
                       database, spec, specs)
from .frames import (Affordance, FrameError, Heartbeat, NavigatorIntent, TurnCommand, affordance, affordances,
                     heartbeat, navigator_intent, parse, parse_affordance, parse_heartbeat,
                     parse_navigator_intent, parse_turn_command, turn_command)
from .transmitter import RollingCounter, Transmitter

__all__ = [
    "BRANCHES", "CONTROLLER_TX", "DIRECTIONS", "DRIVABLE_BITS", "FAULTS", "RUNTIME_TX", "STATES", "DBC_PATH",
    "database", "spec", "specs",
    "Affordance", "FrameError", "Heartbeat", "NavigatorIntent", "TurnCommand", "affordance", "affordances",
    "heartbeat", "navigator_intent", "parse", "parse_affordance", "parse_heartbeat", "parse_navigator_intent",
    "parse_turn_command", "turn_command",
    "RollingCounter", "Transmitter",
    "Receiver", "RxResult", "open_bus", "vcan_available", "DriveController", "FailSafe",
]


def __getattr__(name):
    # Heavier parts load on first use so `import firmware_bridge` stays cheap.
    lazy = {"Receiver": "receiver", "RxResult": "receiver", "open_bus": "bus", "vcan_available": "bus",
            "DriveController": "controller", "FailSafe": "failsafe"}
    if name in lazy:
        import importlib

        return getattr(importlib.import_module(f".{lazy[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
