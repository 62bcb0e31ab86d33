"""What a Result asks of the coordinator node: its command, its outputs and events, and after
a fault the events and the station's safe command.

The slow side of the node's step path (`node`): the common step answers with values the
binding left for it and precomputed layouts, while faults, the on-line sequence and delay
compensation answer with a Result, published here with the generic codec.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hilmesh.coordinator.binding import Binding, Result
from hilmesh.mesh.codec import Message, encode
from hilmesh.mesh.vocab import Source

if TYPE_CHECKING:
    from collections.abc import Callable

NAME = "coordinator"


class Publishing:
    """The node's publication of Results (a mixin of CoordinatorNode)."""

    if TYPE_CHECKING:  # given by CoordinatorNode and its other mixins
        events: Any
        _pubs: dict[str, tuple[Any, Any, Any]]
        _points: dict[str, tuple[int, ...]]
        _mark: Any
        _listener: Callable[[str, int, float, dict[str, float], str], None] | None

        def _group(self, station: str | None) -> str | None: ...

        def _station_ctl_async(self, station: str, req: dict[str, Any]) -> None: ...

    def _command_of(
        self, b: Binding, k: int, result: Result, batches: dict[str, dict[str, bytes]] | None = None
    ) -> None:
        """A Result's command, as `_command` sends the step path's."""
        cmd_pub = self._pubs[b.name][2]
        if result.command is not None and cmd_pub is not None:
            payload = encode(Message(k, result.t_hw, result.command, NAME))
            self._mark(k, self._points[b.name][0])
            self._send(b, cmd_pub, payload, batches)

    def _send(self, b: Binding, pub: Any, payload: bytes, batches: dict[str, Any] | None) -> None:
        group = self._group(b.config.station) if batches is not None else None
        if group is None:
            pub.put(payload)
        else:
            batches.setdefault(group, {})[b.config.station] = payload  # type: ignore[union-attr]

    def _publish(self, b: Binding, result: Result) -> None:
        """Outputs to the vehicle (network and local sink); a fault's events and safe command."""
        if result.aligned is not None:
            self.events.emit("shadow_aligned", binding=b.name, k=b.last_k, **result.aligned)
        for kind, detail in result.events:
            self.events.emit(kind, binding=b.name, **detail)
        if result.online:
            tr = b.transfer
            self.events.emit(
                "online",
                binding=b.name,
                station=b.config.station,
                k=b.last_k,
                shadow=b.model.observe(b.shadow),
                offset=dict(tr.offset) if tr else {},
            )
        out_pub = self._pubs[b.name][0]
        listener = self._listener
        point = self._points[b.name][2]
        for out in result.outputs:
            self._mark(out.k, point)
        for out in result.outputs:
            if listener is not None:
                listener(b.name, out.k, out.t, out.signals, out.source)
            out_pub.put(encode(out))
        if result.fault is not None:
            self._after_trip(b)

    # -- faults ---------------------------------------------------------------------------------
    def _fault_event(self, b: Binding) -> None:
        """The binding's fault, its kind and reason, as an event."""
        self.events.emit(
            "fault",
            binding=b.name,
            station=b.config.station,
            reason=b.fault,
            fault_kind=b.fault_kind,
            k=b.last_k,
        )

    def _after_trip(self, b: Binding) -> None:
        self._fault_event(b)
        self.events.emit(
            "transfer",
            binding=b.name,
            to=Source.MODEL,
            reason="fault",
            k=b.last_k,
            offset=dict(b.transfer.offset) if b.transfer else {},
        )
        if b.hardware is not None:
            self._station_ctl_async(b.hardware.station, {"op": "safe", "why": "binding fault"})
