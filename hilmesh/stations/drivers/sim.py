"""`sim://<component>?rating=NAME`: a component Model in the hardware domain behind the Driver API.

It plays pyserial's `loop://`: a whole station runs without an instrument. With realism off (the
default) it is exactly the coordinator's model path: `apply(setpoints, t)` advances the model from
the last time to t with the previous setpoints held, then latches the new ones; `measure()`
returns the outputs at the current state with the current setpoints (a zero-length step) plus the
inputs echoed back, as a cycler measures both its voltage and its current.

Query options (all off by default so tests can compare exactly):
- `noise_<signal>=STD`: gaussian measurement noise (SI), `quant_<signal>=STEP`: ADC resolution,
  `gain_<signal>=G`: a calibration (gain) error, the measurement is G times the true value;
- `tau_cmd=S`: the instrument follows its command with a first-order lag (exact exponential; the
  model sees the lag's mean over each interval, so a battery's charge stays exact);
- `seed=N` (default 0): the noise generator's seed, so a run repeats;
- faults for tests: `fail_open=1` makes open() raise DriverError, `fail_after=N` the N-th apply,
  `fail_measure_after=N` the N-th measure; `freeze_after=N`: the N-th apply blocks (for
  `freeze_s` seconds, default until close);
- `plant=pybamm` (battery): the unit is PyBaMM's electrochemical lead-acid battery scaled to the
  rating (hilmesh.plants), not the rating's model; `model=loqs` (default) or `full` picks PyBaMM's
  model, `V_rest=V` starts it at a rest voltage; a step it cannot take is a DriverError;
- `marker=PATH`: append a line per apply (with its setpoints), safe(), close() and freeze to
  PATH, so a test can see from outside what reached the instrument;
- anything else is an initial condition for the model (e.g. `SOC=0.5`).
"""

from __future__ import annotations

import math
import random
import threading
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from hilmesh.errors import ConfigError, HilmeshError
from hilmesh.plants import PlantTrip, plant_model
from hilmesh.stations.drivers import Driver, DriverError, physical

if TYPE_CHECKING:
    from hilmesh.similitude.spec import Rating

_INT_OPTIONS = ("seed", "fail_after", "freeze_after", "fail_measure_after", "fail_open")
_FLOAT_OPTIONS = ("tau_cmd", "freeze_s")


class SimDriver(Driver):
    """One component Model stepped in hardware time, with optional instrument realism."""

    def __init__(self, url: str, query: Mapping[str, str]) -> None:
        from hilmesh.components import registry

        self.url = url
        where = f"driver URL {url!r}"
        parts = urlsplit(url)
        component = parts.netloc or parts.path.strip("/")
        if not component:
            raise ConfigError(where, "names no component (sim://battery?rating=NAME)")
        rating_name = query.get("rating")
        if not rating_name:
            raise ConfigError(where, "needs ?rating=NAME", "rating")
        self.spec = registry.spec(component)
        self.component: str = component
        self.rating: Rating = registry.rating(rating_name, kind=component)
        plant = query.get("plant", "1rc")
        self.plant = plant
        try:
            self.model = plant_model(self.rating, plant, query.get("model"))
        except ConfigError as exc:
            raise ConfigError(where, exc.problem, "plant") from None
        self.inputs: tuple[str, ...] = tuple(self.spec.inputs)
        self.outputs: tuple[str, ...] = tuple(self.spec.outputs)
        signals = set(self.inputs) | set(self.outputs)

        self.noise: dict[str, float] = {}
        self.quant: dict[str, float] = {}
        self.gain: dict[str, float] = {}
        options: dict[str, float] = {}
        self.conditions: dict[str, float] = {}
        for key, text in query.items():
            if key in ("rating", "marker", "plant", "model"):
                continue
            number = _number(text, where, key)
            prefix, _, sig = key.partition("_")
            if prefix in ("noise", "quant", "gain") and sig:
                if sig not in signals:
                    known = ", ".join(sorted(signals))
                    raise ConfigError(where, f"unknown signal {sig!r} (signals: {known})", key)
                if number < 0:
                    raise ConfigError(where, "must not be negative", key)
                {"noise": self.noise, "quant": self.quant, "gain": self.gain}[prefix][sig] = number
            elif key in _INT_OPTIONS or key in _FLOAT_OPTIONS:
                options[key] = number
            else:
                self.conditions[key] = number
        self.marker = query.get("marker") or None
        for key in _INT_OPTIONS:
            if key in options and (options[key] != int(options[key]) or options[key] < 0):
                raise ConfigError(where, "must be a whole number >= 0", key)
        self.tau_cmd = options.get("tau_cmd", 0.0)
        if self.tau_cmd < 0:
            raise ConfigError(where, "must not be negative", "tau_cmd")
        self.seed = int(options.get("seed", 0))
        self.fail_after = int(options.get("fail_after", 0))
        self.freeze_after = int(options.get("freeze_after", 0))
        self.fail_measure_after = int(options.get("fail_measure_after", 0))
        self.fail_open = bool(options.get("fail_open", 0))
        self.freeze_s = options.get("freeze_s", math.inf)
        # Check the conditions now: a typo in the URL fails at start, not at open().
        self._initial = self.model.initial(**self.conditions)

        self.physical: dict[str, dict[str, Any]] = {}  # physical faults (emulators.physical)
        self._n_cells = float(self.rating.values.get("n_cells", 1.0))
        self._rng = random.Random(self.seed)
        self._released = threading.Event()
        self._opened = False
        self._reset()

    def _reset(self) -> None:
        self.state: Any = self._initial
        self.command: dict[str, float] = dict.fromkeys(self.inputs, 0.0)
        self.actual: dict[str, float] = dict(self.command)  # what the instrument delivers
        self.t: float | None = None
        self.applies = 0
        self.measures = 0

    # -- Driver ---------------------------------------------------------------------------------
    def open(self) -> None:
        if self.fail_open:
            raise DriverError(f"{self.url}: injected failure on open")
        self._rng.seed(self.seed)
        self._released.clear()
        self._reset()
        self._opened = True

    def apply(self, setpoints: Mapping[str, float], t: float) -> None:
        if not self._opened:
            raise DriverError(f"{self.url}: apply before open")
        self.applies += 1
        if self.applies == self.fail_after:
            raise DriverError(f"{self.url}: injected failure on apply #{self.applies}")
        if self.applies == self.freeze_after:
            self._mark("freeze")
            self._released.wait(None if math.isinf(self.freeze_s) else self.freeze_s)
        if self.marker is not None:
            self._mark("apply " + " ".join(f"{k}={v!r}" for k, v in setpoints.items()))
        last = self.t
        if last is not None and t > last:
            self._advance(t - last)
        self.t = t if last is None or t > last else last
        for sig, value in setpoints.items():
            if sig not in self.command:
                raise DriverError(f"{self.url}: unknown setpoint {sig!r}")
            self.command[sig] = float(value)
        if self.tau_cmd == 0.0:
            self.actual.update(self.command)

    def _advance(self, dt: float) -> None:
        """Step the model over dt with the held command (or its first-order lag)."""
        if self.tau_cmd == 0.0:
            self._step(self.command, dt)
            return
        decay = math.exp(-dt / self.tau_cmd)
        mean_frac = self.tau_cmd / dt * (1.0 - decay)  # mean of the lag's residual over dt
        held: dict[str, float] = {}
        for sig, target in self.command.items():
            start = self.actual[sig]
            held[sig] = target + (start - target) * mean_frac
            self.actual[sig] = target + (start - target) * decay
        self._step(held, dt)

    def _step(self, inputs: Mapping[str, float], dt: float) -> None:
        if self.physical:
            inputs = physical.drive(self.component, self.physical, inputs)
        try:
            self.state, _ = self.model.step(self.state, inputs, dt)
        except PlantTrip as exc:  # the unit's own protection: the station faults on it
            if exc.state is not None:
                self.state = exc.state
            raise DriverError(f"{self.url}: {exc}") from None

    def measure(self) -> dict[str, float]:
        if not self._opened:
            raise DriverError(f"{self.url}: measure before open")
        self.measures += 1
        if self.measures == self.fail_measure_after:
            raise DriverError(f"{self.url}: injected failure on measure #{self.measures}")
        actual = physical.drive(self.component, self.physical, self.actual)
        try:
            _, outputs = self.model.step(self.state, actual, 0.0)
        except PlantTrip as exc:
            raise DriverError(f"{self.url}: {exc}") from None
        out = {**outputs, **actual}
        if self.physical:
            out = physical.sense(self.physical, out, self._n_cells)
        for sig, g in self.gain.items():
            out[sig] *= g
        if self.noise or self.quant:
            gauss = self._rng.gauss
            for sig, std in self.noise.items():
                out[sig] += gauss(0.0, std)
            for sig, q in self.quant.items():
                if q > 0.0:
                    out[sig] = round(out[sig] / q) * q
        return out

    def safe(self) -> None:
        for sig in self.command:
            self.command[sig] = 0.0
            self.actual[sig] = 0.0
        self._mark("safe")

    def close(self) -> None:
        self.safe()
        self._released.set()
        self._opened = False
        self._mark("close")

    def fault_kinds(self) -> Mapping[str, Mapping[str, str]]:
        return physical.kinds_of(self.component)

    def inject(self, fault: str, signal: str | None, params: Mapping[str, float]) -> None:
        try:
            physical.check(self.component, fault, params, self._n_cells)
        except ValueError as exc:
            raise DriverError(f"{self.url}: {exc}") from None
        self.physical[fault] = {**params, "signal": signal}
        self._mark(f"inject {fault}")

    def clear(self, fault: str) -> None:
        self.physical.pop(fault, None)
        self._mark(f"clear {fault}")

    def info(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "backend": "sim",
            "plant": self.plant,
            "component": self.component,
            "rating": self.rating.name,
            "initial": dict(self.conditions),
            "noise": dict(self.noise),
            "quant": dict(self.quant),
            "tau_cmd": self.tau_cmd,
            "seed": self.seed,
            "t": self.t,
            "state": {k: float(v) for k, v in self.model.observe(self.state).items()},
            "physical": {k: dict(v) for k, v in self.physical.items()},
            "faults": {
                "fail_after": self.fail_after,
                "freeze_after": self.freeze_after,
                "fail_measure_after": self.fail_measure_after,
            },
        }

    def _mark(self, what: str) -> None:
        if self.marker is None:
            return
        try:
            with open(self.marker, "a", encoding="utf-8") as f:
                f.write(f"{what} {time.time():.6f}\n")
        except OSError as exc:
            raise DriverError(f"{self.url}: cannot write marker {self.marker}: {exc}") from None


def _number(text: str, where: str, key: str) -> float:
    try:
        number = float(text)
    except ValueError:
        raise ConfigError(where, f"must be a number, got {text!r}", key) from None
    if not math.isfinite(number):
        raise ConfigError(where, f"must be finite, got {text!r}", key)
    return number


def factory(url: str, query: Mapping[str, str]) -> Driver:
    try:
        return SimDriver(url, query)
    except HilmeshError:
        raise
    except KeyError as exc:  # a registry miss surfaces as the name it could not find
        raise HilmeshError(f"driver URL {url!r}: not found: {exc}") from None
