"""CRC-8 SAE J1850 and the end-to-end (E2E) checksum of the nearcubic message set.

The checksum is AUTOSAR E2E profile 1/2-like:

* CRC-8 SAE J1850: polynomial 0x1D (x⁸+x⁴+x³+x²+1), initial value 0xFF, final XOR 0xFF,
  no bit reflection; check value ``crc8(b"123456789") == 0x4B``.
* Input bytes, in this order: the 16-bit data ID of the message, low byte then high byte
  (as AUTOSAR profile 1 "both bytes"), then every payload byte **except** the CRC byte, in
  ascending byte order (so for CRC at byte 0 of an 8-byte frame: bytes 1..7).
* The CRC signal must be a whole, byte-aligned byte; the counter is an ordinary signal
  covered by the CRC.

The data ID is not transmitted; it makes a frame that lands on the wrong ID (or comes from a
differently configured sender) fail the check even when its payload is self-consistent.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CRC8_TABLE", "crc8", "e2e_crc", "e2e_crc_rows"]

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF


def _make_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint8)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return table


#: 256-entry lookup table of CRC-8 SAE J1850 (poly 0x1D): ``table[b]`` is the CRC register
#: after shifting byte ``b`` through a zero register.
CRC8_TABLE: np.ndarray = _make_table()
_TABLE_LIST = CRC8_TABLE.tolist()


def _update(state: int, data: bytes) -> int:
    for b in data:
        state = _TABLE_LIST[state ^ b]
    return state


def crc8(data: bytes, init: int = CRC8_INIT) -> int:
    """CRC-8 SAE J1850 of `data` (init 0xFF, xor-out 0xFF), as a Python int."""
    return _update(init, bytes(data)) ^ CRC8_XOR_OUT


def e2e_crc(payload: bytes, crc_byte: int, data_id: int) -> int:
    """E2E checksum of one payload: CRC over data ID (lo, hi) and all bytes but `crc_byte`."""
    payload = bytes(payload)
    state = _update(CRC8_INIT, bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))
    state = _update(state, payload[:crc_byte] + payload[crc_byte + 1 :])
    return state ^ CRC8_XOR_OUT


def e2e_crc_rows(data: np.ndarray, length: int, crc_byte: int, data_id: int) -> np.ndarray:
    """E2E checksum of many payloads at once.

    Parameters
    ----------
    data : ndarray of uint8, shape (N, M), M >= `length`
        Payloads, one per row; only the first `length` bytes are used.
    length : int
        Payload length in bytes.
    crc_byte : int
        Index of the CRC byte, excluded from the computation.
    data_id : int
        16-bit data ID of the message.

    Returns
    -------
    ndarray of uint8, shape (N,)
        The checksum each frame should carry.
    """
    # The data ID prefix is the same for every row: one scalar state to start all rows from.
    start = _update(CRC8_INIT, bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))
    state = np.full(data.shape[0], start, dtype=np.uint8)
    # One table lookup per byte column, vectorised over the rows (≤ 64 columns).
    for k in range(length):
        if k != crc_byte:
            state = CRC8_TABLE[state ^ data[:, k]]
    return state ^ np.uint8(CRC8_XOR_OUT)
