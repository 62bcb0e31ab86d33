"""A simulated CAN device behind a map: the mirror of the driver, with a component Model inside.

The map's command messages are what the device receives, its measurements what it sends at
their cycle times, so one DBC and one map describe both ends (`hilmesh instrument-sim --model
motor --can ...` is a traction inverter on a dyno, `--model battery` a BMS-fronted battery on a
CAN-commanded cycler). It behaves as such devices do:

- the handshake: the state follows the request one step at a time up the sequence (STANDBY ->
  READY -> RUN), straight down on request; the inputs of the message that carries the request
  (torque, current) act only in the last state, the others (dyno speed, bus voltage) always;
- frames are checked as the driver checks them: `bad_limit` bad frames in a row latch the
  BAD_FRAMES fault; no good command for `cmd_timeout` while enabled latches COMMAND_TIMEOUT;
- a latched fault puts it in the fault state with the inputs at rest, reported in the fault
  message, until the map's reset signal is set while the request is standby;
- a stateful model (a battery) advances on the wall clock between the frames it sends;
- physical faults (a stalled dyno, an open circuit, shorted cells, a failed sensor) come in
  in-band, in vendor frames outside the map (hilmesh.emulators.can.faults).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import can

from hilmesh.components.base import Model
from hilmesh.emulators.can.faults import FaultPort
from hilmesh.stations.drivers.can.bus import Inbox, Outbox
from hilmesh.stations.drivers.can.frames import FrameCodec
from hilmesh.stations.drivers.can.mapping import CanMap, bare_message

log = logging.getLogger(__name__)

MAX_WALL_STEP = 0.05  # s; a long silence is integrated in pieces no longer than this


class CanDevice:
    """One simulated device on one bus; `start()` then frames flow until `stop()`."""

    def __init__(
        self,
        bus: can.BusABC,
        canmap: CanMap,
        model: Model,
        *,
        cmd_timeout: float = 0.1,
        bad_limit: int = 3,
        conditions: Mapping[str, float] | None = None,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.bus = bus
        self.map = canmap
        self.model = model
        self.cmd_timeout = cmd_timeout
        self.now = now
        self.lock = threading.Condition()
        self.state: Any = model.initial(**dict(conditions or {}))
        self.inputs = dict.fromkeys(model.spec.inputs, 0.0)
        hs = canmap.handshake
        self.mode = hs.sequence[0] if hs else 0
        self.fault: str | None = None
        self.events: list[str] = []
        self._t_model = now()
        self._heard: float | None = None
        self._pages: dict[str, int] = {}
        self._gated = {s.name for s in canmap.commands[hs.request[0]].signals} if hs else set()
        commands = [FrameCodec(canmap.db, m) for m in canmap.commands.values()]
        self.inbox = Inbox(commands, bad_limit, self.lock, self._on_command)
        sends = {n: FrameCodec(canmap.db, m) for n, m in canmap.measurements.items()}
        faults = canmap.faults
        if faults is not None and faults.message not in sends:
            sends[faults.message] = FrameCodec(
                canmap.db, bare_message(db_message(canmap, faults.message))
            )
        self.outbox = Outbox(
            bus, sends, {n: c.defaults() for n, c in sends.items()}, self.lock, self._fill
        )
        self.notifier: can.Notifier | None = None
        n_cells = float(model.rating.values.get("n_cells", 1.0))
        self.physical = FaultPort(bus, model.spec.name, n_cells, self.lock, self._event)

    def start(self) -> None:
        self.notifier = can.Notifier(self.bus, [self.inbox, self.physical], timeout=0.05)
        self.outbox.start()
        self.physical.start()

    def stop(self) -> None:
        self.physical.stop()
        self.outbox.stop()
        if self.notifier is not None:
            self.notifier.stop(timeout=1.0)
            self.notifier = None

    def observe(self) -> dict[str, float]:
        """Model state and mode, for tests and the simulator's trace."""
        with self.lock:
            out = {k: float(v) for k, v in self.model.observe(self.state).items()}
            out["mode"] = float(self.mode)
            return out

    # -- received commands (Inbox callback, under the lock) ---------------------------------------
    def _on_command(self, message: str, decoded: dict[str, Any], now: float) -> None:
        self._heard = now
        for name in self.inputs:
            if name in self.inbox.values:
                self.inputs[name] = self.inbox.values[name][0]
        hs, faults = self.map.handshake, self.map.faults
        if hs is None or message != hs.request[0]:
            return
        request = int(decoded[hs.request[1]])
        if self.fault is not None:
            reset = faults.reset if faults else None
            if (
                reset
                and reset[0] == message
                and decoded.get(reset[1])
                and request == hs.sequence[0]
            ):
                self._event(f"fault {self.fault} reset")
                self.fault = None
                self.mode = hs.sequence[0]
            return
        if request not in hs.sequence:
            return
        have, want = hs.sequence.index(self.mode), hs.sequence.index(request)
        if want > have:
            self.mode = hs.sequence[have + 1]  # one state per frame, as contactors close in turn
        elif want < have:
            self.mode = request

    # -- sent frames (Outbox callback, under the lock) ---------------------------------------------
    def _fill(self, message: str, values: dict[str, float]) -> None:
        now = self.now()
        self._watch(now)
        outputs = self._advance(now)
        hs, faults = self.map.handshake, self.map.faults
        mapped = self.map.measurements.get(message)
        if mapped is not None:
            dbc = db_message(self.map, message)
            page = self._page(message, dbc) if mapped.multiplexed else None
            if page is not None:  # the page's own signals only, each in its range
                values.clear()
                values.update(
                    {
                        s.name: clip(0.0, s.minimum, s.maximum)
                        for s in dbc.signals
                        if not s.multiplexer_ids or page in s.multiplexer_ids
                    }
                )
                values[mux_signal(dbc)] = page
            for sig in mapped.signals:
                signal = dbc.get_signal_by_name(sig.dbc)
                if (
                    page is not None
                    and signal.multiplexer_ids
                    and page not in signal.multiplexer_ids
                ):
                    continue
                value = outputs.get(sig.name, 0.0) / sig.factor
                values[sig.dbc] = clip(value, signal.minimum, signal.maximum)
            if hs is not None and message == hs.status[0]:
                values[hs.status[1]] = hs.fault[0] if self.fault and hs.fault else self.mode
            if mapped.echo is not None:  # the alive counter of the last command frame taken
                taken = self.inbox.decoded.get(mapped.echo[1], {})
                counter = self.map.commands[mapped.echo[1]].protection.counter
                values[mapped.echo[0]] = int(taken.get(counter, 0)) if counter else 0
        if faults is not None and message == faults.message:
            values[faults.active] = 1 if self.fault else 0
            if faults.code:
                codes = {name: value for value, name in faults.names.items()}
                values[faults.code] = codes.get(self.fault or "NONE", 0)

    def _watch(self, now: float) -> None:
        """Latch BAD_FRAMES and COMMAND_TIMEOUT."""
        hs = self.map.handshake
        if self.fault is not None:
            return
        if self.inbox.fault is not None:
            self._latch("BAD_FRAMES", self.inbox.fault)
            self.inbox.clear()
        elif hs is not None and self.mode != hs.sequence[0]:
            heard = self._heard if self._heard is not None else -math.inf
            if now - heard > self.cmd_timeout:
                self._latch("COMMAND_TIMEOUT", f"no command for {now - heard:.3f} s")

    def _latch(self, code: str, why: str) -> None:
        self.fault = code
        self._event(f"fault {code}: {why}")
        hs = self.map.handshake
        if hs is not None:
            self.mode = hs.sequence[0]

    def _advance(self, now: float) -> dict[str, float]:
        """Step the model to now with the acting inputs; the outputs, inputs and state."""
        acting = dict(self.inputs)
        hs = self.map.handshake
        if self.fault is not None or (hs is not None and self.mode != hs.sequence[-1]):
            for name in self._gated:
                acting[name] = 0.0
        acting = self.physical.drive(acting)
        dt = now - self._t_model
        self._t_model = now
        try:
            while dt > 0:
                piece = min(dt, MAX_WALL_STEP)
                self.state, _ = self.model.step(self.state, acting, piece)
                dt -= piece
            _, out = self.model.step(self.state, acting, 0.0)
        except Exception as exc:  # a model refusing its input must not kill the device
            self._event(f"model refused {acting}: {exc}")
            return dict(acting)
        observed = {k: float(v) for k, v in self.model.observe(self.state).items()}
        return self.physical.sense({**acting, **observed, **{k: float(v) for k, v in out.items()}})

    def _page(self, message: str, dbc: Any) -> int:
        pages = sorted({i for s in dbc.signals for i in (s.multiplexer_ids or ())})
        index = self._pages.get(message, -1) + 1
        self._pages[message] = index % len(pages)
        return pages[index % len(pages)]

    def _event(self, text: str) -> None:
        log.info("CAN device: %s", text)
        if len(self.events) < 1000:
            self.events.append(text)


def db_message(canmap: CanMap, name: str) -> Any:
    return canmap.db.get_message_by_name(name)


def mux_signal(message: Any) -> str:
    return next(s.name for s in message.signals if s.is_multiplexer)


def clip(value: float, lo: float | None, hi: float | None) -> float:
    if lo is not None and value < lo:
        return float(lo)
    if hi is not None and value > hi:
        return float(hi)
    return value
