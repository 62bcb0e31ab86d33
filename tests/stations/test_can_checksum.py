"""Frame protection: CRC-8 SAE J1850 against the published check values, XOR, alive counters,
and a frame's checksum and counter as the codec writes and checks them."""

from __future__ import annotations

import pytest

from hilmesh.stations.drivers.can.checksum import (
    counter_advanced,
    covered,
    crc8_j1850,
    next_counter,
    xor,
)
from hilmesh.stations.drivers.can.frames import STALE_COUNTER, WRONG_CHECKSUM, FrameCodec
from hilmesh.stations.drivers.can.mapping import load_map

# AUTOSAR SWS CRC Library, CRC8 (SAE J1850) magic check values.
VECTORS = [
    ("00000000", 0x59),
    ("F20183", 0x37),
    ("0FAA0055", 0x79),
    ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB),
    ("926B55", 0x8C),
    ("FFFFFFFF", 0x74),
]


@pytest.mark.parametrize(("data", "crc"), VECTORS)
def test_crc8_j1850_check_values(data: str, crc: int) -> None:
    assert crc8_j1850(bytes.fromhex(data)) == crc


def test_crc8_catalogue_check_and_xor() -> None:
    assert crc8_j1850(b"123456789") == 0x4B
    assert xor(b"\x01\x02\x04\x08") == 0x0F and xor(b"") == 0
    assert covered(b"\x01\x02\x03\x04", 3, None) == b"\x01\x02\x03"
    assert covered(b"\x01\x02\x03\x04", 1, 0x0311) == b"\x11\x03\x01\x03\x04"


def test_alive_counter_rules() -> None:
    assert [next_counter(v, 4) for v in (0, 14, 15)] == [1, 15, 0]
    assert counter_advanced(None, 7, 4, 1)
    assert counter_advanced(15, 0, 4, 1)  # wraps
    assert not counter_advanced(3, 3, 4, 2)  # a frozen sender repeats
    assert counter_advanced(3, 5, 4, 2) and not counter_advanced(3, 6, 4, 2)


def test_codec_writes_what_it_checks() -> None:
    canmap = load_map("motor-inverter")
    codec = FrameCodec(canmap.db, canmap.measurements["INV_Status"])
    reader = FrameCodec(canmap.db, canmap.measurements["INV_Status"])
    values = {**codec.defaults(), "INV_Torque": 12.5, "INV_Speed": 1000.0}
    for k in range(20):
        data = codec.encode(values)
        assert data[6] & 0x0F == k % 16  # the counter nibble
        problem, decoded = reader.check(data)
        assert problem is None and decoded["INV_Torque"] == 12.5
    assert reader.check(data)[0] == STALE_COUNTER  # the same frame again
    broken = bytearray(codec.encode(values))
    broken[1] ^= 0x01
    assert reader.check(bytes(broken))[0] == WRONG_CHECKSUM
    assert reader.check(b"\x00")[0] == WRONG_CHECKSUM


def test_data_id_is_part_of_the_checksum() -> None:
    canmap = load_map("bms-battery")
    pack = canmap.measurements["BMS_Pack"]
    assert pack.protection.data_id == 0x0311
    codec = FrameCodec(canmap.db, pack)
    page = {"BMS_PackMux": 0, "BMS_PackVoltage": 12.0, "BMS_PackCurrent": 0.0}
    data = codec.encode({**codec.defaults(), **page})
    assert data[7] == crc8_j1850(b"\x11\x03" + data[:7])
    assert data[7] != crc8_j1850(data[:7])
