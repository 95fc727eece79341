"""E2E profile 1 CRC-8 (SAE J1850, 0x1D) and counter arithmetic against published vectors."""
import pytest

from firmware_bridge import e2e

# AUTOSAR SWS CRC library, Crc_CalculateCRC8 (SAE J1850) check table.
CRC8_VECTORS = [
    ("00000000", 0x59), ("F20183", 0x37), ("0FAA0055", 0x79), ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB), ("926B55", 0x8C), ("FFFFFFFF", 0x74),
]


def test_check_value_of_123456789_is_0x4b():
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize("hexdata, crc", CRC8_VECTORS)
def test_autosar_crc8_table(hexdata, crc):
    assert e2e.crc8_sae_j1850(bytes.fromhex(hexdata)) == crc


def test_profile1_dataid_both_examples():
    # AUTOSAR E2E profile 1 example: data ID 0x123, 8 zero bytes, CRC in byte 0, counter in byte 1.
    data = bytearray(8)
    assert bytes(e2e.protect(0x123, data, 0)) == bytes.fromhex("cc00000000000000")
    assert bytes(e2e.protect(0x123, data, 1)) == bytes.fromhex("9101000000000000")


def test_data_id_is_folded_in():
    payload = bytearray(bytes.fromhex("0001020304050607"))
    crcs = {e2e.protect(data_id, bytearray(payload), 5)[0] for data_id in (0x1001, 0x1011, 0x1021, 0x1031)}
    assert len(crcs) == 4


def test_protect_keeps_upper_nibble_of_byte_1():
    data = bytearray(bytes.fromhex("00f0000000000000"))
    e2e.protect(0x1001, data, 9)
    assert data[1] == 0xF9


@pytest.mark.parametrize("counter", [-1, 15, 16])
def test_counter_out_of_range_is_refused(counter):
    with pytest.raises(ValueError):
        e2e.protect(0x1001, bytearray(8), counter)


def test_counter_delta_wraps_at_14():
    assert e2e.counter_delta(0, 14) == 1
    assert e2e.counter_delta(5, 5) == 0
    assert e2e.counter_delta(4, 5) == 14
    assert e2e.counter_delta(1, 13) == 3
