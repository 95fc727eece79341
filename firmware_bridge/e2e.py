"""E2E protection in the manner of AUTOSAR E2E profile 1 (CRC-8 SAE J1850, 4-bit counter).

Frame layout shared by every TraceNet message (8-byte classic CAN):
  byte 0       CRC-8 over [data ID low byte, data ID high byte, bytes 1..7]
  byte 1 0..3  rolling counter 0..14 (15 is invalid and rejected), then wraps to 0

Profile 1 (DATAID_BOTH) computes Crc_CalculateCRC8 chained from start value 0xFF with the
final XOR undone; that is the plain SAE J1850 polynomial 0x1D with init 0x00 and no final XOR.
The AUTOSAR Crc library's own CRC-8 (init 0xFF, xor-out 0xFF) is ``crc8_sae_j1850``; its check
value over b"123456789" is 0x4B. The firmware's C twin is firmware_bridge/c/tracenet_e2e.c.
"""
from __future__ import annotations

POLY = 0x1D
COUNTER_MAX = 14  # profile 1: counter runs 0..14
COUNTER_MODULO = COUNTER_MAX + 1


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc8_update(crc: int, data) -> int:
    """Feed bytes into a raw (no init/xor) CRC-8 register with polynomial 0x1D."""
    table = _TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


def crc8_sae_j1850(data) -> int:
    """CRC-8 SAE J1850 as in AUTOSAR's Crc_CalculateCRC8: init 0xFF, final XOR 0xFF."""
    return crc8_update(0xFF, data) ^ 0xFF


def e2e_crc(data_id: int, data) -> int:
    """Profile 1 CRC of an 8-byte frame (DATAID_BOTH): byte 0 is the CRC itself and is skipped."""
    crc = _TABLE[_TABLE[data_id & 0xFF] ^ ((data_id >> 8) & 0xFF)]
    return crc8_update(crc, memoryview(data)[1:])


def protect(data_id: int, data: bytearray, counter: int) -> bytearray:
    """Write the counter (byte 1, low nibble) and then the CRC (byte 0) into ``data`` in place."""
    if not 0 <= counter <= COUNTER_MAX:
        raise ValueError(f"E2E counter must be 0..{COUNTER_MAX}, got {counter}")
    data[1] = (data[1] & 0xF0) | counter
    data[0] = e2e_crc(data_id, data)
    return data


def counter_of(data) -> int:
    return data[1] & 0x0F


def counter_delta(received: int, last: int) -> int:
    """How far ``received`` is ahead of ``last`` on the 0..14 wheel (0: repeated, 1: next)."""
    return (received - last) % COUNTER_MODULO
