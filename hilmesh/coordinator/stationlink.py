"""What the coordinator asks of its stations, over their queryables rather than the step path.

At start each bound station's `info` (its rating and limits: the ScalingLaw is built from them),
the `arm` of every binding that starts on line (it joins at the next step), a `reset` when a
station is back and the rig says `auto_return`, and `safe` with the reason whenever a binding
leaves the hardware. A mixin of CoordinatorNode: these need the node's session, keys, bindings
and lock, and the step path needs none of them.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import zenoh

from hilmesh.coordinator.binding import Binding, Hardware, Result
from hilmesh.coordinator.links import LinkStats
from hilmesh.coordinator.states import State
from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, decode_obj, encode_obj
from hilmesh.mesh.events import EventStream
from hilmesh.mesh.keys import Keys
from hilmesh.rig import Rig
from hilmesh.similitude.law import ScalingLaw


class StationQueries:
    """The coordinator's queries to its stations (see the module's docstring)."""

    rig: Rig
    keys: Keys
    bindings: dict[str, Binding]
    links: dict[str, LinkStats]
    events: EventStream
    _lock: threading.Lock
    _session: zenoh.Session | None
    _stop: threading.Event | None

    if TYPE_CHECKING:  # given by CoordinatorNode and its other mixin

        def _publish(self, b: Binding, result: Result) -> None: ...

    def _attach_stations(self, wait: float) -> None:
        """Ask each bound station for its rating and limits; build the ScalingLaws."""
        deadline = time.monotonic() + wait
        for b in self.bindings.values():
            station = b.config.station
            if station is None:
                continue
            info = self._query(self.keys.info(station), {}, deadline)
            if info is None:
                raise HilmeshError(
                    f"station {station!r} did not answer on {self.keys.info(station)} within "
                    f"{wait:.0f} s: is `hilmesh station {station} --rig {self.rig.path}` running "
                    f"and connected to {', '.join(self.rig.connect)}?"
                )
            try:
                hw = Hardware.from_info(station, info, b.spec.name)
            except ValueError as exc:
                raise HilmeshError(f"binding {b.name!r}: {exc}") from None
            hardware = hw.rating
            law = ScalingLaw(b.spec, b.prototype, hardware)
            with self._lock:
                b.attach(hw, law)
                self.links[station] = LinkStats()
                if info.get("state") == "fault":
                    self._publish(
                        b, b.trip(f"station reports a latched fault: {info.get('fault')}", 0)
                    )
            self.events.emit(
                "attached",
                binding=b.name,
                station=station,
                hardware=hardware.name,
                inputs=dict(law.input_gains),
                outputs=dict(law.output_gains),
                time_factor=law.time_factor,
                unmatched=[e.group for e in law.similarity.unmatched],
            )

    def _arm_for_run(self, wait: float, names: Iterable[str] | None = None) -> None:
        """Arm the station of every binding that starts on line; it joins at the next step."""
        deadline = time.monotonic() + wait
        for name in names if names is not None else list(self.bindings):
            b = self.bindings[name]
            if b.hardware is None or not b.config.online or b.state is not State.STANDBY:
                continue
            self._arm_and_join(b, deadline)

    def _arm_and_join(self, b: Binding, deadline: float) -> str | None:
        """Arm b's station and go on line at the next step; the reason if it cannot."""
        assert b.hardware is not None
        reply = self._query(self.keys.station_ctl(b.hardware.station), {"op": "arm"}, deadline)
        with self._lock:
            if not reply or not reply.get("ok"):
                why = (reply or {}).get("error") or (reply or {}).get("fault") or "no answer"
                reason = f"station {b.hardware.station!r} did not arm: {why}"
                self.events.emit(
                    "arm_refused", binding=b.name, station=b.hardware.station, reason=reason
                )
                return reason
            was = b.want_online
            try:
                b.begin_online()
            except ValueError as exc:
                return str(exc)
            if not was:  # re-arming (a new run) is quiet: the station may have restarted
                self.events.emit("preconditioning", binding=b.name, station=b.hardware.station)
        return None

    def _auto_return(self, b: Binding) -> None:
        """A rig with `auto_return`: a station that is back goes through the on-line sequence."""
        assert b.hardware is not None
        key = self.keys.station_ctl(b.hardware.station)
        self._query(key, {"op": "reset"}, time.monotonic() + 5.0)
        with self._lock:
            if not b.reset():
                return
            self.events.emit("reset", binding=b.name, reason="auto_return")
        why = self._arm_and_join(b, time.monotonic() + 5.0)
        if why is not None:
            self.events.emit("auto_return_failed", binding=b.name, reason=why)

    def _query(self, key: str, req: dict[str, Any], deadline: float) -> dict[str, Any] | None:
        assert self._session is not None
        payload = encode_obj(req)
        stop = self._stop
        while stop is None or not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            for reply in self._session.get(key, payload=payload, timeout=min(1.0, left)):
                if reply.ok is not None:
                    try:
                        return decode_obj(reply.ok.payload.to_bytes())
                    except CodecError:
                        return None
            time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))
        return None

    def _station_ctl_async(self, station: str, req: dict[str, Any]) -> None:
        assert self._session is not None
        with contextlib.suppress(zenoh.ZError):
            self._session.get(
                self.keys.station_ctl(station),
                lambda reply: None,
                payload=encode_obj(req),
                timeout=1.0,
            )
