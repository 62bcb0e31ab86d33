"""The characterisation profile run on a station over the mesh.

The station is asked for its rating and envelope (`station/<s>/info`), armed (`station/<s>/ctl`
{"op": "arm"}), fed one current command per sample on `station/<s>/cmd`, and each command's
measurement (same k) is awaited on `station/<s>/meas` before the next power-to-current conversion.
Whatever happens (window left, station silent, Ctrl-C) the station is sent {"op": "safe"} before
the session closes.

Command times continue the driver's own clock when it reports one (driver_info "t"), so a unit
simulated in command time is not held still by times it has already passed. `speed` paces the
commands against the wall clock: 1 is real time (a real instrument), N runs N
times faster (a sim:// station steps its model by the command times, not the wall clock), 0 sends
each command as soon as the previous one is answered.
"""

from __future__ import annotations

import contextlib
import math
import queue
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from hilmesh.characterize.measure import ProfileRun, run_profile
from hilmesh.characterize.profile import Profile
from hilmesh.errors import HilmeshError
from hilmesh.mesh.codec import CodecError, Message, decode, decode_obj, encode, encode_obj
from hilmesh.mesh.keys import Keys

SOURCE = "characterize"


def query(session: zenoh.Session, key: str, req: dict[str, Any], timeout: float) -> dict[str, Any]:
    """One queryable's decoded reply; HilmeshError when nobody answers in time."""
    deadline = time.monotonic() + timeout
    last = "no reply"
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise HilmeshError(f"nobody answered on {key} within {timeout:g} s ({last})")
        for reply in session.get(key, payload=encode_obj(req), timeout=min(1.0, left)):
            if reply.ok is None:
                last = reply.err.payload.to_string() if reply.err is not None else "error"
                continue
            try:
                return decode_obj(reply.ok.payload.to_bytes())
            except CodecError as exc:
                raise HilmeshError(f"unreadable reply on {key}: {exc}") from None
        time.sleep(min(0.05, max(0.0, deadline - time.monotonic())))


@dataclass(frozen=True)
class StationInfo:
    name: str
    component: str
    rating: dict[str, Any]  # name, component, source, values (SI)
    limits: dict[str, tuple[float, float]]
    state: str
    fault: str | None
    clock: float | None = None  # the driver's own time (s), if it keeps one (sim:// does)
    step: float | None = None  # the station's hardware step: commands are k x step apart
    max_gap: int | None = None  # steps k may skip between two commands

    @property
    def window(self) -> tuple[float, float] | None:
        return self.limits.get("V")

    def resistance(self) -> float:
        """The unit's instantaneous resistance by its rating (ohm, whole unit; 0 if unknown):
        the first guess of how far a current step moves the voltage."""
        v = self.rating.get("values", {})
        try:
            n = float(v.get("n_cells", 1.0))
            per_cell = float(v.get("R_int", v.get("R", 0.0)))
        except (TypeError, ValueError):
            return 0.0
        r = n * per_cell
        return r if math.isfinite(r) and r > 0 else 0.0


def station_info(session: zenoh.Session, keys: Keys, station: str, timeout: float) -> StationInfo:
    info = query(session, keys.info(station), {}, timeout)
    try:
        limits = {s: (float(lo), float(hi)) for s, (lo, hi) in info.get("limits", {}).items()}
        return StationInfo(
            name=str(info["name"]),
            component=str(info["component"]),
            rating=dict(info["rating"]),
            limits=limits,
            state=str(info.get("state", "")),
            fault=info.get("fault"),
            clock=_clock(info.get("driver_info")),
            step=_positive(info.get("step")),
            max_gap=int(info["max_gap"]) if isinstance(info.get("max_gap"), int) else None,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise HilmeshError(f"station {station!r}: info reply lacks {exc}") from None


def _positive(x: object) -> float | None:
    return float(x) if isinstance(x, int | float) and math.isfinite(x) and x > 0 else None


def _clock(driver_info: object) -> float | None:
    t = driver_info.get("t") if isinstance(driver_info, dict) else None
    return float(t) if isinstance(t, int | float) and math.isfinite(t) else None


class StationUnit:
    """`apply(k, t, I)` over the mesh: one command out, the measurement with the same k back."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        station: str,
        speed: float = 1.0,
        timeout: float = 2.0,
        step: float | None = None,
    ) -> None:
        self.session, self.keys, self.station = session, keys, station
        self.speed, self.timeout = speed, timeout
        self.step = step  # the station's grid: its k counts its own steps from the first command
        self._q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._pub = session.declare_publisher(keys.cmd(station))
        self._sub = session.declare_subscriber(
            keys.meas(station), lambda s: self._q.put(s.payload.to_bytes())
        )
        self._t0: float | None = None
        self._wall0 = 0.0
        self.late = 0  # measurements of earlier commands that arrived after their turn
        self.malformed = 0

    def apply(self, k: int, t: float, current: float) -> tuple[float, float]:
        if self._t0 is None:
            self._t0, self._wall0 = t, time.monotonic()
        if self.speed > 0:
            pause = self._wall0 + (t - self._t0) / self.speed - time.monotonic()
            if pause > 0:
                time.sleep(pause)
        if self.step is not None:
            # The station checks t = t_first + k x step: send its k and the time on its grid.
            k = round((t - self._t0) / self.step)
            t = self._t0 + k * self.step
        self._pub.put(encode(Message(k, t, {"I": current}, SOURCE)))
        deadline = time.monotonic() + self.timeout
        while True:
            left = deadline - time.monotonic()
            try:
                payload = self._q.get(timeout=left) if left > 0 else self._q.get_nowait()
            except queue.Empty:
                raise self._silent(k) from None
            try:
                msg = decode(payload)
            except CodecError:
                self.malformed += 1
                continue
            if msg.k != k:
                self.late += 1
                continue
            v = msg.signals.get("V")
            if v is None:
                raise HilmeshError(f"station {self.station!r}: measurement {k} has no V")
            return msg.signals.get("I", current), v

    def _silent(self, k: int) -> HilmeshError:
        why = ""
        try:
            info = station_info(self.session, self.keys, self.station, 1.0)
            why = f" (station state {info.state}" + (
                f", fault: {info.fault})" if info.fault else ")"
            )
        except HilmeshError:
            why = " (and it does not answer info queries)"
        return HilmeshError(
            f"station {self.station!r} did not answer command {k} within {self.timeout:g} s{why}"
        )

    def close(self) -> None:
        for entity in (self._sub, self._pub):
            with contextlib.suppress(Exception):  # exit path: carry on with the rest
                entity.undeclare()


def characterize_station(
    session: zenoh.Session,
    rig: str,
    station: str,
    profile: Profile,
    dt: float,
    cycles: int,
    rest: float = 5.0,
    speed: float = 1.0,
    margin: float = 0.05,
    auto_scale: bool = True,
    timeout: float = 2.0,
    on_sample: Callable[[int, int], None] | None = None,
) -> tuple[StationInfo, ProfileRun]:
    """Arm the station, run the profile inside its voltage window, leave it safe."""
    keys = Keys(rig)
    info = station_info(session, keys, station, timeout=max(timeout, 5.0))
    if info.component not in ("battery", "ultracap"):
        raise HilmeshError(
            f"station {station!r} holds a {info.component}; a current profile needs a battery "
            "or an ultracapacitor"
        )
    if info.window is None:
        raise HilmeshError(f"station {station!r} reports no voltage window (limits.V)")
    if info.step is not None:
        ratio = dt / info.step
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
            raise HilmeshError(
                f"--dt {dt:g} s is not a whole number of the station's steps ({info.step:g} s, "
                "the rig's step): choose --dt as a multiple of it"
            )
        if info.max_gap is not None and round(ratio) > info.max_gap:
            raise HilmeshError(
                f"--dt {dt:g} s spans more than the {info.max_gap} steps the station lets a "
                f"command skip: choose --dt up to {info.max_gap * info.step:g} s"
            )
    unit = StationUnit(session, keys, station, speed, timeout, info.step)
    try:
        reply = query(session, keys.station_ctl(station), {"op": "arm"}, timeout=5.0)
        if not reply.get("ok"):
            raise HilmeshError(f"station {station!r} refused to arm: {reply.get('error')}")
        run = run_profile(
            unit,
            profile,
            dt,
            cycles,
            rest=rest,
            window=info.window,
            margin=margin,
            auto_scale=auto_scale,
            on_sample=on_sample,
            r_hint=info.resistance(),
            current_window=info.limits.get("I"),
            t0=0.0 if info.clock is None else info.clock + dt,
        )
    finally:
        _make_safe(session, keys, station, unit)
    return info, run


def _make_safe(session: zenoh.Session, keys: Keys, station: str, unit: StationUnit) -> None:
    """The station's safe state (zero current), then the unit's keys undeclared, whatever failed.

    Should the station not answer, its own command timeout takes it to its safe state.
    """
    try:
        query(session, keys.station_ctl(station), {"op": "safe"}, timeout=3.0)
    finally:
        unit.close()
