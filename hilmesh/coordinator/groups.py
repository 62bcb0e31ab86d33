"""The coordinator's side of station groups: one batch a step to a process of several stations.

A mixin of CoordinatorNode. When the rig's layout runs two or more stations in one process, and
that process's group token is up, a step's commands to those stations go out as one batch on
`group/<process>/cmd`, and their measurements come back as one on `group/<process>/meas`
(hilmesh.mesh.batch); without the token (not up yet, gone, refused by access control) each
station is commanded on its own key as before, so the choice never loses a step.
"""

from __future__ import annotations

from typing import Any

import zenoh

from hilmesh.mesh.batch import decode_batch, encode_batch
from hilmesh.mesh.codec import CodecError
from hilmesh.mesh.keys import InvalidKey, parse_key
from hilmesh.rig import Rig


class StationGroups:
    """Which stations travel together, whether their group is up, and the batch puts."""

    rig: Rig
    malformed: int
    events: Any

    def _init_groups(self, bound: set[str]) -> None:
        self._group_of: dict[str, str] = {
            station: process
            for process, stations in self.rig.station_groups().items()
            for station in stations
            if station in bound
        }
        self._group_live: set[str] = set()
        self._group_pubs: dict[str, Any] = {}

    def _declare_groups(self, d: Any, on: Any) -> None:
        """Publishers of the batches, their answers' subscriber, and the groups' tokens."""
        if not self._group_of:
            return
        k = self.keys  # type: ignore[attr-defined]
        for process in set(self._group_of.values()):
            self._group_pubs[process] = d.publisher(k.group_cmd(process))
        d.subscriber(k.group_meas_all(), on("meas", self._on_group_meas))
        d.liveliness_subscriber(
            k.group_alive_all(), on("alive", self._on_group_alive), history=True
        )

    def _group(self, station: str | None) -> str | None:
        """The group `station`'s command goes with this step, or None: on its own key."""
        if station is None:
            return None
        process = self._group_of.get(station)
        return process if process in self._group_live else None

    def _send_batches(self, batches: dict[str, dict[str, bytes]]) -> None:
        for process, parts in batches.items():
            try:
                self._group_pubs[process].put(encode_batch(parts))
            except (zenoh.ZError, CodecError) as exc:  # a congested link drops, never stops
                self.events.limited("error", where="batch", error=f"{process}: {exc}")

    def _on_group_alive(self, smp: Any) -> None:
        try:
            process = parse_key(smp.key_expr).name
        except InvalidKey:
            return
        if smp.kind == zenoh.SampleKind.PUT:
            self._group_live.add(process)
        else:
            self._group_live.discard(process)

    def _on_group_meas(self, smp: Any) -> None:
        arrived = self._trace.now()  # type: ignore[attr-defined]
        try:
            parts = decode_batch(smp.payload.to_bytes())
        except CodecError as exc:
            self.malformed += 1
            self.events.limited("malformed", key=str(smp.key_expr), error=str(exc))
            return
        for station, payload in parts.items():
            self._meas(station, payload, smp.timestamp, arrived)  # type: ignore[attr-defined]
