"""A simulated dyno controller speaking the AK protocol, with an engine or motor Model on its shaft.

AK frames (as test-bed and analyzer manuals describe them): STX, one don't-care byte, a 4-letter
function code, a blank, the channel `K0`, optionally a blank and data, ETX. The reply echoes the
code, then an error status digit (0 = no error) and optional data. Codes starting with S switch
the controller's mode (SREM remote, STBY standby, SMAN manual, SRES fault reset), E sets a value,
A reads one. The dyno holds the shaft speed it is given (ideal speed control); the unit under
test (engine throttle or motor torque command) produces the torque the load cell reads.

Modes: the controller powers up in manual (front panel in charge). SREM hands control to the
host and enables the drive; STBY keeps the host in charge with the drive disabled (torque
command zero); SMAN gives control back. Setpoints are refused outside remote (status 1) or with
the drive disabled (status 2); an out-of-range value is refused (status 3) and the old one kept.
A communication watchdog (EWDG seconds) drops to standby and latches a fault (status 9 on every
command until SRES).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hilmesh.components.base import Model
from hilmesh.stations.drivers.ak_wire import AkCode, AkMode

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
PERCENT = 0.01

OK, NOT_REMOTE, DISABLED, OUT_OF_RANGE, UNKNOWN, BAD_DATA, FAULT = 0, 1, 2, 3, 4, 5, 9
MAX_WATCHDOG = 3600.0


@dataclass(frozen=True)
class Channel:
    """One AK value: the model signal behind it, its wire unit (SI per unit) and its range."""

    signal: str
    scale: float
    lo: float  # SI
    hi: float  # SI


def channels(model: Model) -> tuple[dict[str, Channel], dict[str, Channel]]:
    """Setpoint (E) and reading (A) codes for an engine or a motor on the dyno, ranges SI."""
    limits = model.rating.limits

    def rng(sig: str, lo: float, hi: float) -> tuple[float, float]:
        return limits.get(f"{sig}.lo", lo), limits.get(f"{sig}.hi", hi)

    kind = model.spec.name
    if kind == "engine":
        speed = Channel("omega", RPM, *rng("omega", 0.0, 1000.0))
        throttle = Channel("theta_cmd", PERCENT, 0.0, 1.0)
        sets = {"EDRZ": speed, "EGAS": throttle}
        reads = {"ADRZ": speed, "AGAS": throttle, "ADRM": Channel("T", 1.0, -math.inf, math.inf)}
    elif kind == "motor":
        speed = Channel("Omega", RPM, *rng("Omega", -1000.0, 1000.0))
        command = Channel("theta", PERCENT, -1.0, 1.0)
        bus = Channel("V", 1.0, *rng("V", 0.0, 1000.0))
        sets = {"EDRZ": speed, "EGAS": command, "EUBS": bus}
        reads = {
            "ADRZ": speed,
            "AGAS": command,
            "AUBS": bus,
            "ADRM": Channel("T", 1.0, -math.inf, math.inf),
            "AIBS": Channel("I", 1.0, -math.inf, math.inf),
        }
    else:
        raise ValueError(f"no dyno for a {kind} model (engine or motor)")
    return sets, reads


def parse(frame: str) -> tuple[str, str, str] | None:
    """(code, channel, data) of a command frame without STX/ETX, or None if malformed."""
    if len(frame) < 5:
        return None
    code, rest = frame[1:5], frame[5:]
    if not (code.isascii() and code.isalpha() and code.isupper()):
        return None
    if not rest:
        return code, "", ""
    if rest[0] != " ":
        return None
    channel, _, data = rest[1:].partition(" ")
    return code, channel, data


class AkDyno:
    """Dyno controller state machine; `handle(frame) -> reply` without STX/ETX."""

    def __init__(
        self, model: Model, *, watchdog: float = 0.0, now: Callable[[], float] = time.monotonic
    ) -> None:
        self.model = model
        self.sets, self.reads = channels(model)
        self.state: Any = model.initial()
        self.inputs = {name: 0.0 for name in model.spec.inputs}
        self.mode = AkMode.MANUAL
        self.enabled = False
        self.fault: str | None = None
        self.errors: list[int] = []
        self.watchdog = watchdog
        self.now = now
        self._heard = now()
        self.commands = 0
        self.events: list[str] = []

    # -- the wire side -----------------------------------------------------------------------
    def handle(self, frame: str) -> str | None:
        self._heard = self.now()
        self.commands += 1
        parsed = parse(frame)
        if parsed is None:
            self.errors.append(BAD_DATA)
            return None  # no function code to echo: nothing to answer
        code, channel, data = parsed
        if channel not in ("K0", ""):
            return self._reply(code, BAD_DATA)
        try:
            status, reply = self._execute(code, data)
        except ValueError:
            status, reply = BAD_DATA, ""
        if status not in (OK, FAULT):
            self.errors.append(status)
        return self._reply(code, status, reply)

    def poll(self) -> float | None:
        if self.watchdog <= 0 or self.mode is not AkMode.REMOTE or not self.enabled:
            return None
        left = self._heard + self.watchdog - self.now()
        if left > 0:
            return left
        self._standby()
        self.fault = "watchdog"
        self.events.append("watchdog expired: standby, fault latched")
        return None

    def push_error(self, code: int, message: str) -> None:
        self.errors.append(BAD_DATA)

    # -- behaviour ---------------------------------------------------------------------------
    @staticmethod
    def _reply(code: str, status: int, data: str = "") -> str:
        return f" {code} {status}" + (f" {data}" if data else "")

    def _standby(self) -> None:
        self.enabled = False
        if self.mode is not AkMode.MANUAL:
            self.mode = AkMode.STANDBY
        for channel in self.sets.values():
            if channel.scale == PERCENT:  # throttle / torque command to zero
                self.inputs[channel.signal] = 0.0

    def _outputs(self) -> dict[str, float]:
        _, out = self.model.step(self.state, self.inputs, 0.0)
        return {**self.inputs, **{k: float(v) for k, v in out.items()}}

    def _execute(self, code: str, data: str) -> tuple[int, str]:
        if code == AkCode.STATUS:
            return OK, f"{self.mode} {'FAULT' if self.fault else 'OK'}"
        if code == AkCode.ERRORS:
            found, self.errors = self.errors, []
            return OK, " ".join(str(e) for e in found) or "0"
        if code == AkCode.RESET:
            self.fault = None
            self.errors = []
            return OK, ""
        if self.fault is not None and code[0] in "SE" and code != AkMode.MANUAL:
            return FAULT, ""
        if code == AkMode.REMOTE:
            self.mode, self.enabled = AkMode.REMOTE, True
            return OK, ""
        if code == AkMode.STANDBY:
            if self.mode is AkMode.MANUAL:
                return NOT_REMOTE, ""
            self.mode = AkMode.STANDBY
            self._standby()
            return OK, ""
        if code == AkMode.MANUAL:
            self._standby()
            self.mode = AkMode.MANUAL
            return OK, ""
        if code == AkCode.WATCHDOG:
            value = float(data)
            if not 0.0 <= value <= MAX_WATCHDOG:
                return OUT_OF_RANGE, ""
            self.watchdog = value
            return OK, ""
        if code in self.sets:
            return self._set(self.sets[code], data)
        if code in self.reads:
            channel = self.reads[code]
            return OK, f"{self._outputs()[channel.signal] / channel.scale:.6g}"
        return UNKNOWN, ""

    def _set(self, channel: Channel, data: str) -> tuple[int, str]:
        value = float(data) * channel.scale
        if not math.isfinite(value):
            return BAD_DATA, ""
        if self.mode is AkMode.MANUAL:
            return NOT_REMOTE, ""
        if not self.enabled and channel.scale == PERCENT and value != 0.0:
            return DISABLED, ""
        if not channel.lo <= value <= channel.hi:
            return OUT_OF_RANGE, ""
        self.inputs[channel.signal] = value
        return OK, ""
