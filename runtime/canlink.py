"""The daemon's side of the CAN bus (firmware_bridge does the protocol).

- Sending: one firmware_bridge Transmitter, shared by the frame loop and the heartbeat thread.
  A failed send is retried right away (`send_retries`, same frame and counter); failures are
  counted and raise the heartbeat's can_error fault, never an exception; after `reopen_after`
  consecutive failures the bus is shut down and reopened, with backoff.
- Receiving: a thread reads the bus and validates every frame with a firmware_bridge Receiver
  listening to the navigator intent only: incoming frames are untrusted, and anything that does
  not pass (CRC, counter, length, range, ID) is counted and dropped.  An intent older than
  `intent_timeout_ms` falls back to `default_intent`.
- Optional candump log of everything sent and received (python-can's CanutilsLogWriter).
"""
from __future__ import annotations

import threading
import time

from .errors import TraceNetError


class CanOpenError(TraceNetError):
    pass


def open_bus(kwargs: dict):
    """can.Bus(**kwargs); keys left out come from python-can's own config (files, CAN_* env)."""
    try:
        from firmware_bridge.bus import open_bus as fb_open
    except ImportError:  # firmware_bridge without its bus helpers: plain python-can does the same
        fb_open = None
    import can

    try:
        return fb_open(**kwargs) if fb_open else can.Bus(**kwargs)
    except Exception as e:  # noqa: BLE001 - python-can raises many types for a bus that is not there
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CanOpenError(f"[can] cannot open the CAN bus {kwargs or '(python-can config)'}: {msg}") from None


class CanLink:
    def __init__(self, cfg, candump_path: str = "", bus=None, log=print, clock=time.monotonic):
        """cfg: CanConfig.  bus: an already open python-can bus (tests, bench); else cfg.bus opens one."""
        from firmware_bridge import frames
        from firmware_bridge.protocol import CONTROLLER_TX
        from firmware_bridge.receiver import Receiver
        from firmware_bridge.transmitter import RollingCounter

        self.cfg, self.log, self.clock = cfg, log, clock
        self._frames = frames
        self._owns_bus = bus is None
        self.bus = bus
        self.tx = None
        # The link owns the E2E rolling counters (not each Transmitter): a frame drawn while no
        # bus is open, and every reopen, continue one sequence, so the controller never sees a
        # counter repeat when the bus comes up late.
        self.counters = RollingCounter()
        self.rx = Receiver(messages=CONTROLLER_TX, clock=clock)
        self._lock = threading.RLock()  # one sender at a time: counters, retries, reopen
        self._stop = threading.Event()
        self.consecutive_failures = 0
        self.last_failure_time = None
        self.counts = {"sent": 0, "failed": 0, "retried": 0, "reopens": 0, "open_failures": 0, "received": 0,
                       "error_frames": 0}
        self.last_error = ""
        self._next_open = 0.0
        self._backoff = 0.1
        self._intent = None  # (direction, monotonic time accepted)
        self.last_turn_counter = None
        self._dump = None
        self._dump_lock = threading.Lock()
        if candump_path:
            import can

            self._dump = can.CanutilsLogWriter(candump_path, channel=str(cfg.bus.get("channel", "can0")))
        if self.bus is None:
            self._try_open(first=True)
        else:
            self._attach(self.bus)
        self._rx_thread = threading.Thread(target=self._receive_loop, name="can-rx", daemon=True)
        self._rx_thread.start()

    # --- bus life -------------------------------------------------------------------------
    def _attach(self, bus):
        from firmware_bridge.transmitter import Transmitter

        self.bus = bus
        self.tx = Transmitter(bus)
        self.tx.counters = self.counters  # one sequence across opens (see __init__)

    def _try_open(self, first=False):
        try:
            bus = open_bus(self.cfg.bus)
        except CanOpenError as e:
            self.counts["open_failures"] += 1
            if first or self.counts["open_failures"] == 1:
                self.log(f"CAN: {e} (retrying)")
            self.last_error = str(e)
            self._next_open = self.clock() + self._backoff
            self._backoff = min(self._backoff * 2, 2.0)
            return False
        self._attach(bus)
        self._backoff = 0.1
        return True

    def _reopen(self):
        """After repeated failures: shut the bus down and open it again (bus-off, cable, driver)."""
        old, self.bus = self.bus, None
        self.counts["reopens"] += 1
        k = self.counts["reopens"]
        if k & (k - 1) == 0:  # the 1st, 2nd, 4th, 8th ... time: a bus-off that lasts hours reopens ~4x a second
            what = ("reopening the bus" if self._owns_bus
                    else "retrying the bus it was given (it cannot be reopened here)")
            self.log(f"CAN: {self.consecutive_failures} sends failed in a row ({self.last_error}); {what} "
                     f"(time {k}; logged at 1, 2, 4, 8 ... times)")
        if old is not None and self._owns_bus:
            try:
                old.shutdown()
            except Exception:  # noqa: BLE001
                pass
        if self._owns_bus:
            self._try_open()
        else:
            self.bus = old  # a bus we were given cannot be reopened here: keep trying it
        self.consecutive_failures = 0

    # --- sending --------------------------------------------------------------------------
    def _send(self, name: str, msg) -> bool:
        """Send one frame, retrying; never raises."""
        if self._stop.is_set():  # closed: a late sender (a heartbeat thread past its join) must not reopen
            self.counts["failed"] += 1
            return False
        if self.bus is None:
            if self._owns_bus and self.clock() >= self._next_open:
                self._try_open()
            if self.bus is None:
                self._failed("bus not open")
                return False
        for attempt in range(1 + self.cfg.send_retries):
            try:
                ok = self.tx.send(name, msg)
            except Exception as e:  # noqa: BLE001 - e.g. a websocket bus closing under us
                ok = False
                self.tx.last_error = f"{name}: {type(e).__name__}: {e}"
            if ok:
                self.counts["sent"] += 1
                self.consecutive_failures = 0
                self._record(msg, rx=False)
                return True
            if attempt < self.cfg.send_retries:
                self.counts["retried"] += 1
        self._failed(self.tx.last_error or "send failed")
        return False

    def _failed(self, why: str):
        self.counts["failed"] += 1
        self.consecutive_failures += 1
        self.last_failure_time = self.clock()
        self.last_error = why
        if self.consecutive_failures >= self.cfg.reopen_after and self.bus is not None:
            self._reopen()

    def _next(self, name):
        return self.counters.next(name)

    def send_command(self, cmd) -> bool:
        """A runtime.command.Command as the turn command (its E2E counter: .last_turn_counter)."""
        with self._lock:
            self.last_turn_counter = self._next("TurnCommand")
            msg = self._frames.turn_command(cmd.direction, cmd.distance_m, cmd.confidence, cmd.drivable, cmd.valid,
                                            self.last_turn_counter)
            return self._send("TurnCommand", msg)

    def send_affordances(self, branches: dict) -> bool:
        """branches: direction -> {exists, probability, distance_m, bearing_deg}."""
        from firmware_bridge.protocol import AFFORDANCE_MESSAGES, BRANCHES

        with self._lock:
            counters = {d: self._next(AFFORDANCE_MESSAGES[d]) for d in BRANCHES}
            ok = True
            for d, msg in zip(BRANCHES, self._frames.affordances(branches, counters)):
                ok = self._send(AFFORDANCE_MESSAGES[d], msg) and ok
            return ok

    def send_heartbeat(self, state: str, faults, rate_hz: float) -> bool:
        with self._lock:
            msg = self._frames.heartbeat(state, faults, rate_hz, self._next("Heartbeat"))
            return self._send("Heartbeat", msg)

    def error_active(self, now: float, hold_s: float) -> bool:
        return self.last_failure_time is not None and now - self.last_failure_time <= hold_s

    # --- receiving ------------------------------------------------------------------------
    def _receive_loop(self):
        while not self._stop.is_set():
            bus = self.bus
            if bus is None:
                self.rx.check_timeouts()   # the navigator's outage counts while the bus is down too
                self._stop.wait(0.05)
                continue
            try:
                msg = bus.recv(timeout=0.05)
            except Exception as e:  # noqa: BLE001 - a failing bus: the send side reopens it
                self.last_error = f"receive: {type(e).__name__}: {e}"
                self._stop.wait(0.05)
                continue
            self.rx.check_timeouts()   # a navigator gone silent is an outage in the stats too
            if msg is None:
                continue
            self.counts["received"] += 1
            if msg.is_error_frame:  # the controller reports bus errors: raise can_error as a send failure would
                self.counts["error_frames"] += 1
                self.last_failure_time = self.clock()
            self._record(msg, rx=True)
            result = self.rx.feed(msg)
            if result.ok and result.name == "NavigatorIntent":
                direction = result.value.direction
                # "stop" is a valid wish (park at the junction); anything else is a branch name
                self._intent = (direction, self.clock())

    def intent(self, now: float) -> str:
        """The navigator's wanted direction, or the configured default when none is fresh; a
        "stop" that goes stale stays a stop (a navigator that asked to stop and then fell
        silent, or whose frames stopped passing the checks, must not be read as "drive on")."""
        it = self._intent
        # stale at the timeout, as the receiver's messages are (Receiver.is_fresh)
        if it is None or (now - it[1]) * 1000.0 >= self.cfg.intent_timeout_ms:
            return "stop" if it is not None and it[0] == "stop" else self.cfg.default_intent
        return it[0]

    def _record(self, msg, rx: bool):
        if self._dump is None:
            return
        import copy

        m = copy.copy(msg)
        if not rx or not m.timestamp:
            m.timestamp = time.time()
        with self._dump_lock:
            try:
                self._dump.on_message_received(m)
            except Exception:  # noqa: BLE001 - a full disk must not stop the robot
                pass

    def rx_summary(self) -> dict:
        return self.rx.summary()

    def close(self):
        self._stop.set()
        self._rx_thread.join(0.3)
        with self._lock:
            if self.bus is not None and self._owns_bus:
                try:
                    self.bus.shutdown()
                except Exception:  # noqa: BLE001
                    pass
                self.bus = None
        if self._dump is not None:
            with self._dump_lock:
                self._dump.stop()
