"""Vectorised bit extraction and insertion of DBC signals on payload arrays.

The layout of each signal (start bit, length, byte order, signedness, float, scale, offset)
is taken from cantools' parsed :class:`cantools.database.can.Signal`; nothing here parses DBC
text. Payloads are a ``(N, M)`` uint8 array (M = 8 for classic CAN, 64 for CAN FD), one frame a
row, and every operation works on all rows at once.

Bit numbering follows cantools (and the DBC format):

* little endian (Intel, ``@1``): `start` is the LSB; bit ``b`` lives in byte ``b // 8`` at bit
  ``b % 8``; the signal occupies bits ``start .. start+length-1``.
* big endian (Motorola, ``@0``): `start` is the MSB in "sawtooth" numbering. Renumbering bits as
  ``8*byte + (7 - bit)`` makes the signal a contiguous run whose MSB is at the renumbered start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SignalLayout", "extract_physical", "extract_raw", "insert_raw", "physical_to_raw"]


@dataclass(frozen=True)
class SignalLayout:
    """Where one signal lives in the payload and how raw maps to physical.

    Attributes
    ----------
    name : str
    first_byte, n_bytes : int
        Bytes ``first_byte .. first_byte+n_bytes-1`` hold the signal.
    shift : int
        Right shift of the assembled integer (little-endian assembly for Intel signals,
        big-endian for Motorola) that moves the signal's LSB to bit 0.
    length : int
    little_endian, is_signed, is_float : bool
    scale, offset : float
    minimum, maximum : float or None
        Physical limits from the DBC, ``None`` when the DBC gives none.
    """

    name: str
    first_byte: int
    n_bytes: int
    shift: int
    length: int
    little_endian: bool
    is_signed: bool
    is_float: bool
    scale: float | int
    offset: float | int
    minimum: float | None
    maximum: float | None

    @classmethod
    def from_cantools(cls, signal) -> SignalLayout:
        """Layout of a cantools ``Signal``."""
        length = int(signal.length)
        if signal.byte_order == "little_endian":
            lsb = int(signal.start)
            first, last = lsb // 8, (lsb + length - 1) // 8
            shift = lsb % 8
            little = True
        else:
            msb = 8 * (signal.start // 8) + (7 - signal.start % 8)  # renumbered, contiguous
            lsb = msb + length - 1
            first, last = msb // 8, lsb // 8
            shift = 7 - lsb % 8
            little = False
        return cls(
            name=signal.name,
            first_byte=first,
            n_bytes=last - first + 1,
            shift=shift,
            length=length,
            little_endian=little,
            is_signed=bool(signal.is_signed),
            is_float=bool(signal.is_float),
            scale=signal.scale,
            offset=signal.offset,
            minimum=None if signal.minimum is None else float(signal.minimum),
            maximum=None if signal.maximum is None else float(signal.maximum),
        )

    @property
    def end_byte(self) -> int:
        """One past the last byte the signal touches."""
        return self.first_byte + self.n_bytes


def _byte_weights(layout: SignalLayout) -> list[tuple[int, int]]:
    """(byte index, left shift) pairs that assemble the signal's bytes into one integer."""
    idx = range(layout.first_byte, layout.end_byte)
    if layout.little_endian:
        return [(b, 8 * k) for k, b in enumerate(idx)]
    return [(b, 8 * (layout.n_bytes - 1 - k)) for k, b in enumerate(idx)]


def extract_raw(data: np.ndarray, layout: SignalLayout) -> np.ndarray:
    """Raw (unscaled) values of one signal in every row.

    Parameters
    ----------
    data : ndarray of uint8, shape (N, M)
    layout : SignalLayout

    Returns
    -------
    ndarray, shape (N,)
        int64 for signed, uint64 for unsigned, float32/float64 for float signals.
    """
    n = data.shape[0]
    if layout.n_bytes <= 8:
        acc = np.zeros(n, dtype=np.uint64)
        for b, sh in _byte_weights(layout):
            acc |= data[:, b].astype(np.uint64) << np.uint64(sh)
        acc >>= np.uint64(layout.shift)
    else:
        # An unaligned 64-bit signal spans 9 bytes: drop the shifted-out low bits of the
        # first (Intel) or last (Motorola) byte before assembling, so 64 bits suffice.
        acc = np.zeros(n, dtype=np.uint64)
        for b, sh in _byte_weights(layout):
            col = data[:, b].astype(np.uint64)
            total = sh - layout.shift
            if total >= 0:
                acc |= col << np.uint64(total)
            else:
                acc |= col >> np.uint64(-total)
    if layout.length < 64:
        acc &= np.uint64((1 << layout.length) - 1)
    if layout.is_float:
        if layout.length == 32:
            return acc.astype(np.uint32).view(np.float32)
        return acc.view(np.float64)
    if layout.is_signed:
        signed = acc.view(np.int64).copy()
        if layout.length < 64:
            sign = np.int64(1 << (layout.length - 1))
            signed = (signed ^ sign) - sign  # sign-extend a `length`-bit two's complement
        return signed
    return acc


def extract_physical(data: np.ndarray, layout: SignalLayout) -> np.ndarray:
    """Physical values ``raw * scale + offset`` as float64, shape (N,).

    Same IEEE operations as cantools' ``raw_value * scale + offset``, so the values are
    bit-identical to cantools' per-frame decode for raw values below 2**53.
    """
    raw = extract_raw(data, layout)
    with np.errstate(invalid="ignore"):  # signalling-NaN float payloads stay NaN, quietly
        return raw.astype(np.float64) * layout.scale + layout.offset


def physical_to_raw(values: np.ndarray, layout: SignalLayout) -> np.ndarray:
    """Raw values for physical `values`, rounding half to even as cantools does.

    Raises
    ------
    ValueError
        If a value is not finite or its raw value does not fit the signal (never clipped).
    """
    v = np.asarray(values, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise ValueError(
            f"Expected finite values for signal `{layout.name}`, got {v[bad[0]]} at index {bad[0]}"
        )
    raw_f = (v - layout.offset) / layout.scale
    if layout.is_float:
        return raw_f.astype(np.float32 if layout.length == 32 else np.float64)
    raw = np.round(raw_f)
    if layout.is_signed:
        lo, hi = -(2 ** (layout.length - 1)), 2 ** (layout.length - 1) - 1
    else:
        lo, hi = 0, 2**layout.length - 1
    out = np.flatnonzero((raw < lo) | (raw > hi))
    if out.size:
        i = out[0]
        raise ValueError(
            f"Expected values of signal `{layout.name}` to fit {layout.length} bits "
            f"(raw {lo}..{hi}), got {v[i]} (raw {raw[i]:.0f}) at index {i}"
        )
    return raw.astype(np.int64) if layout.is_signed else raw.astype(np.uint64)


def insert_raw(data: np.ndarray, layout: SignalLayout, raw: np.ndarray) -> None:
    """Write raw values of one signal into every row of `data` in place (inverse of extract)."""
    if layout.is_float:
        bits = np.asarray(raw).view(np.uint32 if layout.length == 32 else np.uint64)
        bits = bits.astype(np.uint64)
    else:
        bits = np.asarray(raw).astype(np.int64).view(np.uint64) if layout.is_signed else raw
        bits = np.asarray(bits, dtype=np.uint64)
    if layout.length < 64:
        bits = bits & np.uint64((1 << layout.length) - 1)
    # Mask of the signal's bits in the assembled integer, applied byte by byte.
    for b, sh in _byte_weights(layout):
        total = sh - layout.shift
        sig_mask = (1 << layout.length) - 1
        if total >= 0:
            byte_mask = (sig_mask >> total) & 0xFF if total < 64 else 0
            byte_val = (bits >> np.uint64(total)) & np.uint64(0xFF) if total < 64 else 0
        else:
            byte_mask = (sig_mask << -total) & 0xFF
            byte_val = (bits << np.uint64(-total)) & np.uint64(0xFF)
        if byte_mask == 0:
            continue
        keep = np.uint8(~byte_mask & 0xFF)
        data[:, b] = (data[:, b] & keep) | (
            np.asarray(byte_val, dtype=np.uint64) & np.uint64(byte_mask)
        ).astype(np.uint8)
