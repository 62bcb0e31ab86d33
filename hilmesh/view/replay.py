"""The prototype model's states (SOC, ...) for display, replayed from each step's inputs.

States are not on the mesh (only a component's inputs and outputs are), yet an operator wants
to see the pack's SOC. The view steps its own copy of the binding's prototype model on the
inputs the sim host publishes, from the run's first step on; a view that joins a run late, or
misses a step, says so instead of showing a wrong SOC. This is the model under the sim host's
inputs, not the hardware's state.
"""

from __future__ import annotations

import threading
from typing import Any

from hilmesh.components import registry
from hilmesh.rig import BindingConfig


class StateReplay:
    """One binding's prototype model, stepped on every `sim/<binding>/in` in order of k."""

    def __init__(self, cfg: BindingConfig, step: float, first_k: int) -> None:
        self.spec = registry.spec(cfg.component)
        self.model = registry.model(registry.rating(cfg.prototype, cfg.component))
        self.initial = dict(cfg.initial)
        self.dt = step
        self.first_k = first_k
        self.state: Any = self.model.initial(**self.initial)
        self.next_k = first_k
        self.lost = False  # a step was missed: the replayed state no longer follows the run
        self._lock = threading.Lock()
        self.has_states = bool(self.spec.names("state"))

    def on_input(self, k: int, inputs: dict[str, float]) -> dict[str, float] | None:
        """Step on the inputs of step k; the state at the end of the step, or None when the
        replay cannot follow (joined late, a step missing, inputs incomplete)."""
        with self._lock:
            if k == self.first_k:  # a run from its start (again, after a restart of the host)
                self.state = self.model.initial(**self.initial)
                self.lost = False
                self.next_k = k
            if self.lost or k != self.next_k:
                if k > self.next_k:
                    self.lost = True
                return None
            if any(name not in inputs for name in self.spec.inputs):
                self.lost = True
                return None
            self.state, _ = self.model.step(self.state, inputs, self.dt)
            self.next_k = k + 1
            return {n: float(v) for n, v in self.model.observe(self.state).items()}

    def describe(self) -> str:
        if self.lost:
            return "lost (a step was missed or the view joined mid-run)"
        if self.next_k == self.first_k:
            return "waiting for the run's first step"
        return f"following (k {self.next_k - 1})"
