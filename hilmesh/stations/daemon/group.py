"""StationGroup: the stations of one process, commanded together and answering together.

The coordinator sends one batch a step on `group/<process>/cmd` (hilmesh.mesh.batch) while the
group's liveliness token is up; the group hands each part to its station, in the Zenoh callback
that brought it, collects the measurements and puts them back as one batch on
`group/<process>/meas`: one wake-up and one put a step for the process instead of one per
station. Each station still subscribes to its own `station/<name>/cmd`, so a coordinator that
does not see the group's token (gone, or refused by the router's access control) commands the
stations one by one and nothing is lost. A malformed batch is counted and logged, and no part of
it reaches an instrument.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from hilmesh.mesh.batch import decode_batch, encode_batch
from hilmesh.mesh.codec import CodecError
from hilmesh.mesh.keys import Keys
from hilmesh.stations.daemon.node import StationNode

Log = Callable[[str], None]


class StationGroup:
    """The batch path of `stations` (StationNodes of one process), named as the layout does."""

    def __init__(self, process: str, stations: Sequence[StationNode], keys: Keys) -> None:
        self.process = process
        self.stations = {s.name: s for s in stations}
        self.keys = keys
        self.counters = {"batches": 0, "malformed": 0, "unknown": 0}
        self._decls: list[Any] = []
        self._put: Callable[[bytes], Any] | None = None
        self.log: Log = print

    def open(self, session: zenoh.Session) -> None:
        """Declare the batch keys, then the token that tells the coordinator to use them."""
        k = self.keys
        pub = session.declare_publisher(k.group_meas(self.process))
        self._decls.append(pub)
        self._put = pub.put
        self._decls.append(session.declare_subscriber(k.group_cmd(self.process), self._on_batch))
        self._decls.append(session.liveliness().declare_token(k.group_alive(self.process)))

    def close(self) -> None:
        """Token first: the coordinator goes back to commanding each station on its own key."""
        for decl in reversed(self._decls):
            with contextlib.suppress(Exception):  # the session may be closing already
                decl.undeclare()
        self._decls.clear()
        self._put = None

    def _on_batch(self, sample: zenoh.Sample) -> None:
        try:
            parts = decode_batch(sample.payload.to_bytes())
        except CodecError as exc:
            self.counters["malformed"] += 1
            if self.counters["malformed"] <= 3:
                self.log(f"hilmesh group {self.process}: malformed batch dropped: {exc}")
            return
        self.counters["batches"] += 1
        answers: dict[str, bytes] = {}
        for name, payload in parts.items():
            station = self.stations.get(name)
            if station is None:
                self.counters["unknown"] += 1
                continue
            sink: list[bytes] = []
            station.command(payload, sink)
            if sink:
                answers[name] = sink[-1]
        put = self._put
        if answers and put is not None:
            with contextlib.suppress(zenoh.ZError, CodecError):  # a congested link drops
                put(encode_batch(answers))
