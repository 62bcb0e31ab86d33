"""Frame protection: alive counters and checksums as CAN devices use them (pure functions).

A command or status frame carries an alive counter that advances by one per frame (modulo its
bit width) and a checksum over the frame's other bytes, so a receiver can tell a frozen sender
(the counter stands still) and a corrupted or misrouted frame (the checksum is wrong).

- `crc8_j1850`: CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final XOR 0xFF, not
  reflected), the CRC of AUTOSAR's E2E profiles; check value of b"123456789" is 0x4B;
- `xor`: the XOR of the bytes, the simplest checksum some inverters and BMSs use.

Both are taken over an optional 16-bit data ID (low byte, then high byte, as AUTOSAR's E2E
profile 1 does to tell messages apart) followed by every payload byte except the checksum byte.
"""

from __future__ import annotations

from collections.abc import Callable

_POLY = 0x1D


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ _POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _table()


def crc8_j1850(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc = _TABLE[crc ^ byte]
    return crc ^ 0xFF


def xor(data: bytes) -> int:
    out = 0
    for byte in data:
        out ^= byte
    return out


METHODS: dict[str, Callable[[bytes], int]] = {"crc8_j1850": crc8_j1850, "xor": xor}


def covered(payload: bytes, checksum_byte: int, data_id: int | None) -> bytes:
    """The bytes a checksum is taken over: the data ID (if any), then the payload without the
    checksum byte."""
    head = b"" if data_id is None else bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))
    return head + payload[:checksum_byte] + payload[checksum_byte + 1 :]


def next_counter(value: int, bits: int) -> int:
    return (value + 1) % (1 << bits)


def counter_advanced(last: int | None, value: int, bits: int, max_step: int) -> bool:
    """True when an alive counter moved forward by 1..max_step (modulo 2**bits) since `last`;
    a counter that repeats (a sender that froze) or jumps further is stale."""
    if last is None:
        return True
    step = (value - last) % (1 << bits)
    return 1 <= step <= max_step
