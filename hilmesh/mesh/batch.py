"""Batches: the step messages of several stations of one process, carried as one message.

Stations that share a process take their commands together and answer together: one put and one
wake-up a step for the process, not one per station (`group/<process>/cmd` and `.../meas`). A
batch is a msgpack map of station name to that station's step message, exactly the bytes it would
have had on `station/<name>/cmd` or `.../meas`; so the recorder and the view split a batch back
into the per-station messages every reader knows, byte for byte, and each part is checked by the
same codec as a lone message. Decoding is strict: a batch that is not exactly that shape raises
CodecError, and nothing of it is used.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping

import msgpack

from hilmesh.mesh.codec import MAX_NAME, MAX_PAYLOAD, CodecError
from hilmesh.mesh.keys import NAME_PATTERN, Keys, parse_key

MAX_PARTS = 64
"""Most stations one batch may carry (one process seldom drives more than a handful)."""


def encode_batch(parts: Mapping[str, bytes]) -> bytes:
    """One message of the parts (station -> its encoded step message)."""
    if not 0 < len(parts) <= MAX_PARTS:
        raise CodecError(f"a batch carries 1..{MAX_PARTS} parts, got {len(parts)}")
    payload: bytes = msgpack.packb(parts, use_bin_type=True)
    if len(payload) > MAX_PAYLOAD:
        raise CodecError(f"batch of {len(payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    return payload


def decode_batch(payload: bytes | bytearray | memoryview) -> dict[str, bytes]:
    """The parts of a batch; CodecError for anything but a map of station names to bytes."""
    if len(payload) > MAX_PAYLOAD:
        raise CodecError(f"batch of {len(payload)} bytes exceeds MAX_PAYLOAD={MAX_PAYLOAD}")
    if not payload:
        raise CodecError("empty batch")
    try:
        body = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_map_len=MAX_PARTS,
            max_array_len=0,
            max_ext_len=0,
            max_str_len=MAX_NAME,
            max_bin_len=MAX_PAYLOAD,
        )
    except Exception as exc:  # every unpacker failure is bad input
        raise CodecError(f"not a batch ({type(exc).__name__}: {exc})"[:200]) from None
    if type(body) is not dict or not body:
        raise CodecError(f"a batch must be a non-empty map, got {type(body).__name__}")
    for name, part in body.items():
        if type(name) is not str or NAME_PATTERN.fullmatch(name) is None:
            raise CodecError(f"batch part name {name!r:.70} is not a station name")
        if type(part) is not bytes:
            raise CodecError(f"batch part {name!r} must be bytes, got {type(part).__name__}")
    return body


def split(key: str, payload: bytes) -> Iterator[tuple[str, bytes]]:
    """The per-station (key, payload) pairs of a batch put on `group/<p>/cmd` or `.../meas`;
    CodecError if the key is not a batch's or the batch is malformed."""
    info = parse_key(key)
    if info.kind == "group_cmd":
        station_key = Keys(info.rig).cmd
    elif info.kind == "group_meas":
        station_key = Keys(info.rig).meas
    else:
        raise CodecError(f"{key} is not a batch key")
    for station, part in decode_batch(payload).items():
        yield station_key(station), part
