"""One mapped message as bytes: encode with its alive counter and checksum, check and decode.

Shared by the driver and the simulated devices so both ends of a bus speak the same DBC the
same way. cantools does the bit packing and scaling; this adds the frame protection.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import can

from hilmesh.stations.drivers.can.checksum import METHODS, counter_advanced, covered, next_counter
from hilmesh.stations.drivers.can.mapping import MessageMap

WRONG_CHECKSUM, STALE_COUNTER = "wrong checksum", "stale alive counter"


class FrameCodec:
    """Encode / check / decode one message of a map."""

    def __init__(self, db: Any, mapped: MessageMap, max_step: int = 1) -> None:
        self.mapped = mapped
        self.message = db.get_message_by_name(mapped.name)
        self.protection = mapped.protection
        self.max_step = max_step
        self._checksum = METHODS[self.protection.method] if self.protection.method else None
        self.counter = 0  # the next counter value to send
        self.last_counter: int | None = None  # the last one received

    def defaults(self) -> dict[str, float]:
        """A value for every signal of the message: its DBC initial value, else 0 in range."""
        out: dict[str, float] = {}
        for sig in self.message.signals:
            if sig.multiplexer_ids:
                continue  # a page's signals come with their page
            low = sig.minimum if sig.minimum is not None else 0.0
            high = sig.maximum if sig.maximum is not None else 0.0
            value = 0.0 if low <= 0.0 <= high else low
            if sig.raw_initial is not None:
                value = sig.raw_initial * sig.scale + sig.offset
            out[sig.name] = value
        return out

    def encode(self, values: Mapping[str, float]) -> bytes:
        """The payload with the next alive counter and its checksum (raises cantools errors for
        a value outside its signal's range: callers check before the wire)."""
        p = self.protection
        data = dict(values)
        if p.counter is not None:
            data[p.counter] = self.counter
            self.counter = next_counter(self.counter, p.counter_bits)
        if p.checksum is not None:
            data[p.checksum] = 0
        payload = bytearray(self.message.encode(data, scaling=True, strict=True))
        if self._checksum is not None:
            payload[p.checksum_byte] = self._checksum(
                covered(bytes(payload), p.checksum_byte, p.data_id)
            )
        return bytes(payload)

    def frame(self, values: Mapping[str, float]) -> can.Message:
        return can.Message(
            arbitration_id=self.mapped.frame_id,
            is_extended_id=self.mapped.extended,
            data=self.encode(values),
        )

    def check(self, data: bytes) -> tuple[str | None, dict[str, Any]]:
        """(problem or None, decoded raw-named values): a wrong checksum or a counter that did
        not advance is a problem; the decoded values are only to be used when there is none."""
        p = self.protection
        if self._checksum is not None:
            if len(data) <= p.checksum_byte:
                return WRONG_CHECKSUM, {}
            if data[p.checksum_byte] != self._checksum(covered(data, p.checksum_byte, p.data_id)):
                return WRONG_CHECKSUM, {}
        try:
            decoded = self.message.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception:  # a frame too short or with an unknown page is as bad as a wrong CRC
            return WRONG_CHECKSUM, {}
        if p.counter is not None:
            value = int(decoded[p.counter])
            fresh = counter_advanced(self.last_counter, value, p.counter_bits, self.max_step)
            self.last_counter = value
            if not fresh:
                return STALE_COUNTER, decoded
        return None, decoded
