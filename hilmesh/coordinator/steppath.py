"""The coordinator's step path: a step's inputs to commands and answers, a measurement to the
vehicle's output, under the node's lock, in the thread the data arrives on.

`step` takes a step's inputs (called by the in-process step link of a composed rig, or by the
Zenoh callback of `sim/<b>/in`), `_meas` a station's measurement (its key's callback, or a part
of its group's batch); every output goes to `sim/<b>/out` and to the output listener, if one is
set (the in-process step link: the critical path is a call, not a publication, and every key is
still published for the recorder).

The common step makes no object of its own: each binding leaves its command's values and its
answer in place (`Binding.take_input`, `take_read`), packed here by precomputed layouts
(`codec.Layout`, the bytes `encode` makes). What the step path needs of a binding is one tuple,
its lane (`_wire`), looked up once a step; a station's measurement is read by the layout learnt
from its first one and taken by places, no map made; the staleness look runs only once a
pending step may be overdue; the trace's marks only when tracing. A Result (faults, the on-line
sequence, compensation) goes to `published`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from hilmesh.coordinator.binding import Binding, Did, Result
from hilmesh.mesh.codec import CodecError, Layout, unpack_step
from hilmesh.mesh.keys import InvalidKey, parse_key

if TYPE_CHECKING:
    import threading

    from hilmesh.coordinator.links import LinkStats

_REFUSED, _COMMAND, _MODEL, _HARDWARE, _SLOW = (
    Did.REFUSED,
    Did.COMMAND,
    Did.MODEL,
    Did.HARDWARE,
    Did.SLOW,
)
MAX_LAID_OUT = 64
"""A station's measurement of at most this many signals is read by its layout, once learnt."""

Listener = Callable[[str, int, float, dict[str, float], str], None]
"""Told every output: (binding, k, t, signals, source)."""


class StepPath:
    """The step path of CoordinatorNode (a mixin)."""

    if TYPE_CHECKING:  # given by CoordinatorNode and its other mixins
        bindings: dict[str, Binding]
        links: dict[str, LinkStats]
        events: Any
        _lock: threading.Lock
        _pubs: dict[str, tuple[Any, Any, Any]]
        _layouts: dict[str, tuple[Layout, Layout, Layout]]
        _meas_layouts: dict[str, Layout]
        _in_layouts: dict[str, Layout]
        _timeouts: dict[str, float]
        _points: dict[str, tuple[int, ...]]
        _listener: Listener | None
        _batches: dict[str, dict[str, bytes]]
        _group_of: dict[str, str]
        _trace: Any
        _mark: Any
        _tracing: bool
        _stale_at: float
        _lanes: dict[str, tuple[Any, ...]]
        _station_lanes: dict[str, tuple[Any, ...]]

        def _command_of(
            self, b: Binding, k: int, result: Result, batches: dict[str, Any] | None = None
        ) -> None: ...

        def _send(self, b: Binding, pub: Any, payload: bytes, batches: Any) -> None: ...

        def _send_batches(self, batches: dict[str, dict[str, bytes]]) -> None: ...

        def _publish(self, b: Binding, result: Result) -> None: ...

        def _check_stale(self, now: float) -> None: ...

    def _wire(self, name: str, out: Any, model: Any, cmd: Any) -> None:
        """Binding `name`'s publishers (out, model, its station's command or None), and its lane
        of the step path: the binding, the three publishers, the three layouts (command, model,
        hardware) and the three trace points (cmd, meas, out), looked up once a step."""
        b = self.bindings[name]
        self._pubs[name] = (out, model, cmd)
        lane = (b, out, model, cmd, *self._layouts[name], *self._points[name])
        self._lanes[name] = lane
        if b.config.station:
            self._station_lanes[b.config.station] = lane

    def listen(self, listener: Listener) -> None:
        """Every output also goes to `listener` (called under the lock, from the thread that
        produced it), before it is published; set before activation, and the inputs are then
        handed to `step` rather than taken from `sim/<b>/in`."""
        self._listener = listener

    def step(self, k: int, t: float, inputs: Mapping[str, dict[str, float]]) -> dict[str, str]:
        """Step k of the bindings named in `inputs`: every command goes out first, so the stations
        work in parallel (each packed with its step's reference, from the same state), then the
        references and immediate outputs are published. Returns the bindings whose input was
        refused, with why."""
        lanes, tracing = self._lanes, self._tracing
        with self._lock:
            now = time.monotonic()  # under the lock: every step's `sent` is after the last look
            batches, grouped = self._batches, bool(self._group_of)
            refs: list[tuple[Any, bytes]] = []
            others: list[Binding] = []
            for name, signals in inputs.items():
                b, _, model_pub, cmd_pub, cmd, model, _, point, _, _ = lanes[name]
                did = b.take_input(k, t, signals, now)
                if did == _COMMAND and cmd_pub is not None:
                    payload = cmd.pack(k, b.t_hw, b.cmd_values)
                    if tracing:
                        self._mark(k, point)
                    if grouped:
                        self._send(b, cmd_pub, payload, batches)
                    else:
                        cmd_pub.put(payload)
                    refs.append((model_pub, model.pack_map(k, t, b.model_out)))
                    continue
                if did == _SLOW:
                    self._command_of(b, k, b.result, batches)
                others.append(b)
            if batches:
                self._send_batches(batches)
                batches.clear()
            for pub, payload in refs:
                pub.put(payload)
            refused: dict[str, str] = {}
            for b in others:
                if (why := self._after_input(b, k, t)) is not None:
                    refused[b.name] = why
            if now >= self._stale_at:
                self._stale(now)
            return refused

    def _after_input(self, b: Binding, k: int, t: float) -> str | None:
        """Step k's reference and immediate answer (after every command of the step is out);
        why its input was refused, or None."""
        did = b.did
        if did == _REFUSED:
            self.events.limited("refused", binding=b.name, k=k, reason=b.refused)
            return b.refused
        _, out_pub, model_pub, _, _, model, _, _, _, point = self._lanes[b.name]
        if did == _SLOW:
            r: Result = b.result  # type: ignore[assignment]
            if r.refused is not None:
                self.events.limited("refused", binding=b.name, k=k, reason=r.refused)
            if r.model_out is not None:
                model_pub.put(model.pack_map(k, t, r.model_out))
            self._publish(b, r)
            return r.refused
        model_pub.put(model.pack_map(k, t, b.model_out))
        if did == _MODEL:
            self._answer(b, out_pub, model, point)
        return None

    def _stale(self, now: float) -> None:
        """`_check_stale` from the step path, and when to look next: no pending step can be
        overdue before the soonest of their send times plus their binding's staleness limit
        (a step sent from now on: now plus the least limit), so most steps skip the look. The
        watchdog's own look, every few ms, is not put off (a limit tuned down meanwhile)."""
        self._check_stale(now)
        timeouts = self._timeouts
        soonest = now + min(timeouts.values(), default=math.inf)
        for b in self.bindings.values():
            if b.pending:  # the warm-up's longer limit only puts the step's due time off
                due = min(p.sent for p in b.pending.values()) + timeouts[b.name]
                soonest = min(soonest, due)
        self._stale_at = soonest

    def _on_input(self, smp: Any) -> None:
        try:
            name = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        b = self.bindings.get(name)
        if b is None:
            return
        payload = smp.payload.to_bytes()
        layout = self._in_layouts.get(name)  # as for a measurement: learnt from a good one
        got = layout.unpack(payload) if layout is not None else None
        if layout is not None and got is not None:
            self._step_input(b, got[0], got[1], dict(zip(layout.names, got[2:], strict=False)))
            return
        try:
            body = unpack_step(payload, b.spec.inputs, b.spec.inputs)
        except CodecError as exc:
            b.counters.malformed += 1
            self.events.limited("malformed", binding=name, key=str(smp.key_expr), error=str(exc))
            return
        if layout is None:
            self._in_layouts[name] = Layout(tuple(body["s"]), body.get("src", ""))
        self._step_input(b, body["k"], body["t"], body["s"])

    def _step_input(self, b: Binding, k: int, t: float, inputs: dict[str, float]) -> None:
        """One binding's input from the mesh (under the lock): as `step`, for one binding."""
        now = time.monotonic()
        did = b.take_input(k, t, inputs, now)
        # The command first: the station's round trip is the critical path, the rest overlaps it.
        if did == _COMMAND:
            self._command(self._lanes[b.name], k, None)
        elif did == _SLOW:
            self._command_of(b, k, b.result)  # type: ignore[arg-type]
        self._after_input(b, k, t)
        if now >= self._stale_at:
            self._stale(now)

    def _command(
        self, lane: tuple[Any, ...], k: int, batches: dict[str, dict[str, bytes]] | None
    ) -> None:
        """The binding's command (`cmd_values` at `t_hw`) on its station's key, or into
        `batches` when its station takes it with the rest of its process's stations (sent
        once every binding is done)."""
        b, _, _, cmd_pub, layout, _, _, point, _, _ = lane
        if cmd_pub is None:
            return
        payload = layout.pack(k, b.t_hw, b.cmd_values)
        if self._tracing:
            self._mark(k, point)
        if batches is None or not self._group_of:
            cmd_pub.put(payload)
        else:
            self._send(b, cmd_pub, payload, batches)

    def _on_meas(self, smp: Any) -> None:
        arrived = self._trace.now()
        try:
            station = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        self._meas(station, smp.payload.to_bytes(), smp.timestamp, arrived)

    def _meas(self, station: str, payload: bytes, stamp: Any, arrived: int) -> None:
        """One station's measurement (alone on its key, or a part of its group's batch)."""
        lane = self._station_lanes.get(station)
        if lane is None:
            return
        b, out_pub, _, _, _, _, hardware, _, at_meas, at_out = lane
        if stamp is not None and (link := self.links.get(station)) is not None:
            link.add(time.time() - stamp.get_time().timestamp())
        layout = self._meas_layouts.get(station)
        got = layout.unpack(payload) if layout is not None else None
        if got is not None:  # the station's layout, read by struct, taken by places
            if self._tracing:
                self._mark(got[0], at_meas, arrived)
            did = b.take_read(got)
        else:
            try:
                body = unpack_step(payload)
            except CodecError as exc:
                b.counters.malformed += 1
                if b.pending:
                    self._publish(b, b.trip(f"garbage measurement ({exc})", b.last_t))
                return
            k, meas = body["k"], body["s"]
            if layout is None and len(meas) <= MAX_LAID_OUT:  # learnt once, from a good one
                self._meas_layouts[station] = Layout(tuple(meas), body.get("src", ""))
                b.read_as(tuple(meas))
            if self._tracing:
                self._mark(k, at_meas, arrived)
            did = b.take_measurement(k, meas)
        if did == _HARDWARE:  # as `_answer`, inline: the common case of every step
            k, t, out = b.out_k, b.out_t, b.out
            if self._tracing:
                self._mark(k, at_out)
            if self._listener is not None:  # the sim host goes on while the output is put
                self._listener(b.name, k, t, out, hardware.source)
            out_pub.put(hardware.pack_map(k, t, out))
        elif did == _SLOW:
            self._publish(b, b.result)

    def _answer(self, b: Binding, pub: Any, layout: Layout, point: int) -> None:
        """The step path's answer (`out` of step `out_k`) to the vehicle: network and sink."""
        k, t, out = b.out_k, b.out_t, b.out
        if self._tracing:
            self._mark(k, point)
        listener = self._listener
        if listener is not None:
            listener(b.name, k, t, out, layout.source)  # the sim host goes on meanwhile
        pub.put(layout.pack_map(k, t, out))
