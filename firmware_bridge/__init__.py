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
    quantise(value, scale, offset) -> raw int, rounding halves away from zero like the C side

Sending (firmware_bridge.transmitter; never raises on bus errors, returns False and counts):
    tx = Transmitter(bus, send_timeout_s=0.005, listener=None)   # listener: e.g. can.Logger("x.log")
    tx.send_turn_command(direction, distance_m, confidence, drivable, valid=True) -> bool
    tx.send_affordances(branches) -> bool
    tx.send_heartbeat(state, faults=(), rate_hz=0.0) -> bool
    tx.send_navigator_intent(direction) -> bool
    tx.send(name, msg) -> bool                   # an already built frame
    tx.counts / tx.errors / tx.sent / tx.last_error / tx.counters.next(name)

Receiving (firmware_bridge.receiver; never raises on garbage):
    rx = Receiver(messages=CONTROLLER_TX, clock=time.monotonic)   # the runtime listens to NavigatorIntent
    result = rx.feed(msg, now=None)              # RxResult(kind, name, value); result.ok
    rx.feed_at_ms(msg, now_ms)                   # same, integer milliseconds (tests, C comparisons)
    rx.check_timeouts() -> names that just timed out;  rx.latest(name) -> last accepted value
    rx.is_fresh(name), rx.age_s(name), rx.counts (kind -> n), rx.accepted, rx.rejected, rx.summary() -> dict
    kinds: ok, counter_skipped (both accepted); error_frame, remote_frame, unknown_id,
    bad_length, bad_crc, bad_counter, out_of_range, counter_repeated, counter_out_of_order,
    counter_sync, malformed

Buses (firmware_bridge.bus, firmware_bridge.remote):
    open_bus(**kwargs)   # can.Bus(...) honouring python-can config files and CAN_INTERFACE/CAN_CHANNEL;
                         # raises bus.BusError (a ValueError) with one readable line
    vcan_available("vcan0") -> (bool, reason)
    LoopbackBridge(...) / spawn_loopback_bridge(...)   # python-can-remote on 127.0.0.1 only

Drive controller (firmware_bridge.controller; `tracenet controller-sim` wraps it):
    ctl = DriveController(bus, intent="straight", clock=time.monotonic, log=None, echo=None, recorder=None)
    ctl.handle(msg) -> RxResult; ctl.tick() -> Decision(drive, reason, command); ctl.poll(timeout)
    ctl.run(duration_s, stop_event) -> summary dict; ctl.set_intent(d); ctl.decision; ctl.summary()
    FailSafe (firmware_bridge.failsafe): no valid turn command for 200 ms, or heartbeat fault -> stop;
        on_turn_command(now_ms, cmd), on_heartbeat(hb), decide(now_ms) -> Decision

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
