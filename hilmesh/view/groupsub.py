"""A station's key as the view watches it when the station's process batches its steps.

Stations of one process send their commands and measurements as one batch on `group/<p>/...`
(hilmesh.mesh.batch), and alone on `station/<s>/...` only when the batch path is down; the view
watches both and gives back this station's part, so its panels do not care which path ran.
"""

from __future__ import annotations

from typing import Any

from hilmesh.mesh.batch import decode_batch
from hilmesh.mesh.codec import CodecError


class _Bytes:
    __slots__ = ("data",)

    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class Part:
    """A sample's stand-in: what the view reads of it is its payload."""

    __slots__ = ("payload",)

    def __init__(self, data: bytes) -> None:
        self.payload = _Bytes(data)


class GroupWatch:
    """Two subscribers (the station's own key and its group's batch key) read as one."""

    def __init__(self, own: Any, batch: Any, station: str) -> None:
        self.own, self.batch, self.station = own, batch, station
        self.malformed = 0

    def try_recv(self) -> Any:
        got = self.own.try_recv()
        if got is not None:
            return got
        while (sample := self.batch.try_recv()) is not None:
            try:
                part = decode_batch(sample.payload.to_bytes()).get(self.station)
            except CodecError:
                self.malformed += 1
                continue
            if part is not None:
                return Part(part)
        return None

    def undeclare(self) -> None:
        self.own.undeclare()
        self.batch.undeclare()
