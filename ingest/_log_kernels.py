"""Compiled line parsers for the text log formats (numba, ``cache=True``).

Each kernel parses the lines of one block of bytes into preallocated per-line arrays. A
kernel only accepts the plain shape of a data frame of its format (what loggers write for
ordinary frames); every other line gets status :data:`SLOW` and is decided in Python by the
format's own line classifier, which uses python-can's reader for anything that may be a
frame. So the kernels only need to be right on what they accept, and they accept exactly
what python-can parses the same way:

* numbers: decimal ``digits[.digits]`` with at most 17 significant digits and 22 decimals
  (then ``M / 10**k`` is one correctly rounded division of two exact doubles, the same double
  as Python's ``float``); hex fields of pure hex digits;
* any byte ≥ 0x80 in a line sends it to Python (str.split treats some of them as spaces).

Status per line: :data:`BLANK` (nothing but spaces), :data:`FRAME`, :data:`SLOW`.
Flags per frame: bits :data:`F_EXT`, :data:`F_REMOTE`, :data:`F_ERROR`, :data:`F_FD`,
:data:`F_BRS`, :data:`F_ESI`, :data:`F_RX`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

BLANK, FRAME, SLOW = 0, 1, 2
F_EXT, F_REMOTE, F_ERROR, F_FD, F_BRS, F_ESI, F_RX = 1, 2, 4, 8, 16, 32, 64

#: Widest payload a frame can carry (CAN FD).
MAX_PAYLOAD = 64
_MAX_DIGITS = 17
_POW10 = np.array([10.0**k for k in range(23)])
_DLC2LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], dtype=np.int64)
_LEN2DLC = np.array(
    [min(k, 15) for k in range(9)]
    + [next(d for d, n in enumerate(_DLC2LEN) if n >= k) for k in range(9, 65)],
    dtype=np.int64,
)


_ERRORFRAME = np.frombuffer(b"ErrorFrame", dtype=np.uint8).copy()

# ASCII whitespace as Python's str.split sees it
_WS = np.zeros(256, dtype=np.bool_)
_WS[[9, 10, 11, 12, 13, 28, 29, 30, 31, 32]] = True


@njit(cache=True, inline="always")
def _is_ws(c):
    return _WS[c]


@njit(cache=True, inline="always")
def _hexval(c):
    if 48 <= c <= 57:
        return c - 48
    if 65 <= c <= 70:
        return c - 55
    if 97 <= c <= 102:
        return c - 87
    return -1


@njit(cache=True, inline="always")
def _skip_ws(buf, i, end):
    while i < end and _is_ws(buf[i]):
        i += 1
    return i


@njit(cache=True, inline="always")
def _tok_end(buf, i, end):
    while i < end and not _is_ws(buf[i]):
        i += 1
    return i


@njit(cache=True)
def _decimal(buf, i, end, pow10):
    """``digits[.digits]`` exactly filling [i, end) → (value, ok)."""
    m = 0
    nd = 0
    frac = 0
    seen_dot = False
    any_digit = False
    for k in range(i, end):
        c = buf[k]
        if 48 <= c <= 57:
            any_digit = True
            if nd > 0 or c != 48:
                nd += 1
            if nd > _MAX_DIGITS:
                return 0.0, False
            m = m * 10 + (c - 48)
            if seen_dot:
                frac += 1
        elif c == 46 and not seen_dot:
            seen_dot = True
        else:
            return 0.0, False
    if not any_digit or frac > 22 or buf[end - 1] == 46 or buf[i] == 46:
        return 0.0, False
    return m / pow10[frac], True


@njit(cache=True)
def _hex(buf, i, end):
    """Pure hex digits filling [i, end) (1..16 digits) → (value, ok)."""
    if end <= i or end - i > 16:
        return 0, False
    v = 0
    for k in range(i, end):
        h = _hexval(buf[k])
        if h < 0:
            return 0, False
        v = v * 16 + h
    return v, True


@njit(cache=True)
def _int_base(buf, i, end, base):
    """Digits in `base` (10 or 16) filling [i, end) → (value, ok)."""
    if end <= i or end - i > 15:
        return 0, False
    v = 0
    for k in range(i, end):
        h = _hexval(buf[k])
        if h < 0 or h >= base:
            return 0, False
        v = v * base + h
    return v, True


@njit(cache=True, inline="always")
def _zero_pad(data, r, n):
    # rows are scratch (not zeroed): classic width padded here, wider blocks by the caller
    for j in range(n, 8):
        data[r, j] = 0


@njit(cache=True)
def split_lines(buf, n):
    """Line starts and ends (exclusive of the newline) of `buf` holding `n` newlines, and
    whether any byte is ≥ 0x80. The last line may lack its newline.
    """
    high = False
    last_open = buf.size > 0 and buf[buf.size - 1] != 10
    m = n + 1 if last_open else n
    starts = np.empty(m, dtype=np.int64)
    ends = np.empty(m, dtype=np.int64)
    r = 0
    a = 0
    for k in range(buf.size):
        c = buf[k]
        if c == 10:
            starts[r] = a
            ends[r] = k
            r += 1
            a = k + 1
        elif c >= 128:
            high = True
    if last_open:
        starts[r] = a
        ends[r] = buf.size
    return starts, ends, high


@njit(cache=True)
def _line_has_high(buf, a, b):
    for k in range(a, b):
        if buf[k] >= 128:
            return True
    return False


@njit(cache=True)
def parse_candump(buf, starts, ends, high, status, ts, ident, flags, dlc, length, data):
    """candump -L: ``(<s>) <channel> <id>#<hex>`` / ``<id>##<flag><hex>`` [`` R``/`` T``].

    Remote frames, error frames and odd digit counts go to Python.
    """
    for r in range(starts.size):
        a = starts[r]
        b = ends[r]
        if high and _line_has_high(buf, a, b):
            status[r] = SLOW
            continue
        a = _skip_ws(buf, a, b)
        while b > a and _is_ws(buf[b - 1]):
            b -= 1
        if a == b:
            status[r] = BLANK
            continue
        status[r] = SLOW
        # token 1: (<seconds>)
        e1 = _tok_end(buf, a, b)
        if e1 - a < 3 or buf[a] != 40 or buf[e1 - 1] != 41:
            continue
        t, ok = _decimal(buf, a + 1, e1 - 1, _POW10)
        if not ok:
            continue
        s2 = _skip_ws(buf, e1, b)
        e2 = _tok_end(buf, s2, b)  # channel
        if e2 == s2:
            continue
        s3 = _skip_ws(buf, e2, b)
        e3 = _tok_end(buf, s3, b)  # frame
        s4 = _skip_ws(buf, e3, b)
        e4 = _tok_end(buf, s4, b)
        rx = True
        if s4 < b:
            # python-can: a 4th token only if the line ends in " r" / " t"
            if e4 - s4 != 1 or e4 != b or buf[s4 - 1] != 32:
                continue
            c = buf[s4] | 32
            if c == 114:
                rx = True
            elif c == 116:
                rx = False
            else:
                continue
        hashpos = -1
        for k in range(s3, e3):
            if buf[k] == 35:
                hashpos = k
                break
        if hashpos < 0:
            continue
        nid = hashpos - s3
        if nid != 3 and nid != 8:
            continue
        cid, ok = _hex(buf, s3, hashpos)
        if not ok:
            continue
        p = hashpos + 1
        f = F_EXT if nid > 3 else 0
        if rx:
            f |= F_RX
        if p < e3 and buf[p] == 35:  # CAN FD: ##<flag digit>
            if p + 1 >= e3:
                continue
            fl = buf[p + 1] - 48
            if fl < 0 or fl > 9:
                continue
            f |= F_FD
            if fl & 1:
                f |= F_BRS
            if fl & 2:
                f |= F_ESI
            p += 2
        nhex = e3 - p
        if cid & 0x20000000 and cid & 0x80:
            # error frame: python-can keeps only the time (Message defaults: extended, rx)
            # the data must still be what the record pattern allows: hex pairs or R<digits>
            okdata = True
            if p < e3 and buf[p] == 82 and not f & F_FD:
                for k in range(p + 1, e3):
                    if not (48 <= buf[k] <= 57):
                        okdata = False
            elif nhex % 2:
                okdata = False
            else:
                for k in range(p, e3):
                    if _hexval(buf[k]) < 0:
                        okdata = False
            if not okdata:
                continue
            ts[r] = t
            ident[r] = 0
            flags[r] = F_ERROR | F_EXT | F_RX
            dlc[r] = 0
            length[r] = 0
            _zero_pad(data, r, 0)
            status[r] = FRAME
            continue
        if p < e3 and buf[p] == 82 and not f & F_FD:
            # remote frame 'R[<decimal dlc>]' (the pattern python-can is given allows no more)
            code = 0
            if p + 1 < e3:
                code, ok = _int_base(buf, p + 1, e3, 10)
                if not ok:
                    continue
            ts[r] = t
            ident[r] = cid & 0x1FFFFFFF
            flags[r] = f | F_REMOTE
            dlc[r] = code
            length[r] = 0
            _zero_pad(data, r, 0)
            status[r] = FRAME
            continue
        nhex = e3 - p
        if nhex % 2 or nhex // 2 > MAX_PAYLOAD:
            continue
        if p < e3 and (buf[p] | 32) == 114:
            continue  # 'r', or remote with FD flags: python-can decides
        bad = False
        for j in range(nhex // 2):
            hi = _hexval(buf[p + 2 * j])
            lo = _hexval(buf[p + 2 * j + 1])
            if hi < 0 or lo < 0:
                bad = True
                break
            data[r, j] = hi * 16 + lo
        if bad:
            continue
        ts[r] = t
        ident[r] = cid & 0x1FFFFFFF
        flags[r] = f
        dlc[r] = nhex // 2
        length[r] = nhex // 2
        _zero_pad(data, r, length[r])
        status[r] = FRAME


@njit(cache=True)
def parse_asc(buf, starts, ends, high, base, status, ts, ident, flags, dlc, length, data):
    """Vector ASC data frames: classic ``<t> <ch> <id>[x] Rx|Tx d <dlc> <bytes>…`` and
    ``<t> CANFD <ch> Rx|Tx <id>[x] [name] <brs> <esi> <dlc> <len> <bytes>…``.

    Remote and error frames, headers and events go to Python. Numbers are in `base`
    (ids, DLCs, bytes) as the header's ``base hex|dec`` says; the FD data length is decimal.
    """
    for r in range(starts.size):
        a = starts[r]
        b = ends[r]
        if high and _line_has_high(buf, a, b):
            status[r] = SLOW
            continue
        a = _skip_ws(buf, a, b)
        while b > a and _is_ws(buf[b - 1]):
            b -= 1
        if a == b:
            status[r] = BLANK
            continue
        status[r] = SLOW
        e0 = _tok_end(buf, a, b)
        t, ok = _decimal(buf, a, e0, _POW10)
        if not ok:
            continue
        # python-can's record regex wants digits '.' digits
        dot = False
        for k in range(a, e0):
            if buf[k] == 46:
                dot = True
        if not dot:
            continue
        s1 = _skip_ws(buf, e0, b)
        e1 = _tok_end(buf, s1, b)
        is_fd = (
            e1 - s1 == 5
            and buf[s1] == 67
            and buf[s1 + 1] == 65
            and buf[s1 + 2] == 78
            and buf[s1 + 3] == 70
            and buf[s1 + 4] == 68
        )
        if is_fd:
            # CANFD <ch> <dir> <id> [name] <brs> <esi> <dlc> <len> <data>
            s2 = _skip_ws(buf, e1, b)
            e2 = _tok_end(buf, s2, b)
            _, ok = _int_base(buf, s2, e2, 10)
            if not ok:
                continue
            s3 = _skip_ws(buf, e2, b)
            e3 = _tok_end(buf, s3, b)
            if e3 == s3:
                continue
            rx = e3 - s3 == 2 and buf[s3] == 82 and buf[s3 + 1] == 120
            s4 = _skip_ws(buf, e3, b)
            e4 = _tok_end(buf, s4, b)
            if e4 == s4:
                continue
            f = F_FD
            idend = e4
            if (buf[e4 - 1] | 32) == 120:
                f |= F_EXT
                idend = e4 - 1
            cid, ok = _int_base(buf, s4, idend, base)
            if not ok:
                continue
            s5 = _skip_ws(buf, e4, b)
            e5 = _tok_end(buf, s5, b)
            if e5 == s5:
                continue
            alldig = True
            for k in range(s5, e5):
                if not (48 <= buf[k] <= 57):
                    alldig = False
            if alldig:
                sb, eb = s5, e5
            else:
                sb = _skip_ws(buf, e5, b)
                eb = _tok_end(buf, sb, b)
            se = _skip_ws(buf, eb, b)
            ee = _tok_end(buf, se, b)
            sd = _skip_ws(buf, ee, b)
            ed = _tok_end(buf, sd, b)
            sl = _skip_ws(buf, ed, b)
            el = _tok_end(buf, sl, b)
            if el == sl or ee == se or ed == sd or eb == sb:
                continue
            code, ok = _int_base(buf, sd, ed, base)
            if not ok or code > 15:
                continue
            n, ok = _int_base(buf, sl, el, 10)
            if not ok or n == 0 or n > MAX_PAYLOAD or _DLC2LEN[code] != n:
                continue  # remote frame (0) or a DLC mismatch python-can warns about
            if eb - sb == 1 and buf[sb] == 49:
                f |= F_BRS
            if ee - se == 1 and buf[se] == 49:
                f |= F_ESI
            if rx:
                f |= F_RX
            p = el
            got = 0
            bad = False
            while got < n:
                p = _skip_ws(buf, p, b)
                q = _tok_end(buf, p, b)
                if q == p:
                    break
                v, ok = _int_base(buf, p, q, base)
                if not ok or v > 255:
                    bad = True
                    break
                data[r, got] = v
                got += 1
                p = q
            if bad or (got < n and p < b):
                continue
            if got != n:
                # python-can needs at least one token after the length; fewer bytes than
                # the length says is what it reads too, but it is rare: let Python decide
                continue
            ts[r] = t
            ident[r] = cid
            flags[r] = f
            dlc[r] = n
            length[r] = n
            _zero_pad(data, r, length[r])
            status[r] = FRAME
            continue
        # classic: <ch> <id>[x] <dir> <d> <dlc> <bytes>
        _, ok = _int_base(buf, s1, e1, 10)
        if not ok:
            continue
        s2 = _skip_ws(buf, e1, b)
        e2 = _tok_end(buf, s2, b)
        if e2 == s2:
            continue
        if e2 - s2 == 10:
            word = True
            for k in range(10):
                if buf[s2 + k] != _ERRORFRAME[k]:
                    word = False
            if word:  # "<t> <ch> ErrorFrame …": python-can keeps time and channel
                ts[r] = t
                ident[r] = 0
                flags[r] = F_ERROR | F_EXT | F_RX
                dlc[r] = 0
                length[r] = 0
                _zero_pad(data, r, 0)
                status[r] = FRAME
                continue
        f = 0
        idend = e2
        if (buf[e2 - 1] | 32) == 120:
            f |= F_EXT
            idend = e2 - 1
        cid, ok = _int_base(buf, s2, idend, base)
        if not ok:
            continue
        s3 = _skip_ws(buf, e2, b)
        e3 = _tok_end(buf, s3, b)
        if e3 - s3 != 2 or buf[s3 + 1] != 120 or (buf[s3] != 82 and buf[s3] != 84):
            continue
        if buf[s3] == 82:
            f |= F_RX
        s4 = _skip_ws(buf, e3, b)
        e4 = _tok_end(buf, s4, b)
        if e4 == s4:
            continue
        s5 = _skip_ws(buf, e4, b)
        e5 = _tok_end(buf, s5, b)
        if (buf[s4] | 32) == 114:
            # remote frame: an optional DLC token, read in `base` when it is all digits
            code = 0
            alldig = e5 > s5
            for k in range(s5, e5):
                if not (48 <= buf[k] <= 57):
                    alldig = False
            if alldig:
                code, ok = _int_base(buf, s5, e5, base)
                if not ok:
                    continue
            ts[r] = t
            ident[r] = cid
            flags[r] = f | F_REMOTE
            dlc[r] = code
            length[r] = 0
            _zero_pad(data, r, 0)
            status[r] = FRAME
            continue
        code, ok = _int_base(buf, s5, e5, base)
        if not ok:
            continue
        n_dlc = _DLC2LEN[code] if code <= 15 else 64
        n = min(8, n_dlc)
        p = e5
        got = 0
        bad = False
        while got < n:
            p = _skip_ws(buf, p, b)
            q = _tok_end(buf, p, b)
            if q == p:
                break
            v, ok = _int_base(buf, p, q, base)
            if not ok or v > 255:
                bad = True
                break
            data[r, got] = v
            got += 1
            p = q
        if bad:
            continue
        ts[r] = t
        ident[r] = cid
        flags[r] = f
        dlc[r] = n_dlc
        length[r] = got
        _zero_pad(data, r, length[r])
        status[r] = FRAME


_B64 = np.full(256, -1, dtype=np.int64)
for _i, _c in enumerate(b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/"):
    _B64[_c] = _i


@njit(cache=True)
def parse_csv(buf, starts, ends, high, b64, status, ts, ident, flags, dlc, length, data):
    """python-can CSV: ``<t>,<hex id>,<ext>,<remote>,<error>,<dlc>,<base64>``."""
    commas = np.empty(6, dtype=np.int64)
    for r in range(starts.size):
        a = starts[r]
        b = ends[r]
        if high and _line_has_high(buf, a, b):
            status[r] = SLOW
            continue
        while b > a and (buf[b - 1] == 13 or buf[b - 1] == 10):
            b -= 1
        if _skip_ws(buf, a, b) == b:
            status[r] = BLANK
            continue
        status[r] = SLOW
        nc = 0
        for k in range(a, b):
            if buf[k] == 44:
                if nc == 6:
                    nc = 7
                    break
                commas[nc] = k
                nc += 1
        if nc != 6:
            continue
        t, ok = _decimal(buf, a, commas[0], _POW10)
        if not ok:
            continue
        s = commas[0] + 1
        if commas[1] - s > 2 and buf[s] == 48 and (buf[s + 1] | 32) == 120:
            s += 2
        cid, ok = _hex(buf, s, commas[1])
        if not ok:
            continue
        f = F_RX
        bad = False
        for j in range(3):
            s = commas[1 + j] + 1
            if commas[2 + j] - s != 1:
                bad = True
                break
            c = buf[s]
            if c == 49:
                f |= (F_EXT, F_REMOTE, F_ERROR)[j]
            elif c != 48:
                bad = True
                break
        if bad:
            continue
        code, ok = _int_base(buf, commas[4] + 1, commas[5], 10)
        if not ok:
            continue
        # base64 payload, strict: alphabet, '=' padding only at the end
        s = commas[5] + 1
        e = b
        while e > s and buf[e - 1] == 61:
            e -= 1
        npad = b - e
        nchar = e - s
        if (nchar + npad) % 4 or npad > 2 or (npad and (nchar + npad) == 0):
            continue
        nbytes = nchar * 3 // 4
        if nbytes > MAX_PAYLOAD or (npad == 0 and nchar % 4) or (npad and nchar % 4 != 4 - npad):
            continue
        acc = 0
        bits = 0
        out = 0
        for k in range(s, e):
            v = b64[buf[k]]
            if v < 0:
                bad = True
                break
            acc = (acc << 6) | v
            bits += 6
            if bits >= 8:
                bits -= 8
                data[r, out] = (acc >> bits) & 0xFF
                out += 1
        if bad:
            continue
        if bits and (acc & ((1 << bits) - 1)):
            continue  # non-zero padding bits: let Python's b64decode decide
        ts[r] = t
        ident[r] = cid
        flags[r] = f
        dlc[r] = code
        length[r] = out
        _zero_pad(data, r, length[r])
        status[r] = FRAME


@njit(cache=True)
def parse_trc(
    buf,
    starts,
    ends,
    high,
    layout,
    start_time,
    status,
    ts,
    ident,
    flags,
    dlc,
    length,
    data,
):
    """PEAK TRC data lines, columns given by `layout` (see ``_log_trc.kernel_layout``).

    layout = [version, col_O, col_T, col_B, col_I, col_d, col_L, col_l, col_D, ncols]
    (-1 for an absent column); version 100 (1.0 / unknown), 101, 103 or 200 (2.x).
    """
    version = layout[0]
    toks_s = np.empty(64, dtype=np.int64)
    toks_e = np.empty(64, dtype=np.int64)
    for r in range(starts.size):
        a = starts[r]
        b = ends[r]
        if high and _line_has_high(buf, a, b):
            status[r] = SLOW
            continue
        a = _skip_ws(buf, a, b)
        while b > a and _is_ws(buf[b - 1]):
            b -= 1
        if a == b:
            status[r] = BLANK
            continue
        status[r] = SLOW
        if buf[a] == 59:  # ';' comment
            continue
        nt = 0
        p = a
        while p < b and nt < 64:
            q = _tok_end(buf, p, b)
            toks_s[nt] = p
            toks_e[nt] = q
            nt += 1
            p = _skip_ws(buf, q, b)
        if p < b:
            continue
        f = F_RX
        if version == 200:
            ncols = layout[9]
            if nt < ncols - 1:
                continue
            cT, cO, cI, cd, cD = layout[2], layout[1], layout[4], layout[5], layout[8]
            if cT < 0 or cO < 0 or cI < 0 or cd < 0 or cD != ncols - 1:
                continue
            # type DT only (FD/RR/… go to Python)
            if toks_e[cT] - toks_s[cT] != 2 or buf[toks_s[cT]] != 68 or buf[toks_s[cT] + 1] != 84:
                continue
            off, ok = _decimal(buf, toks_s[cO], toks_e[cO], _POW10)
            if not ok:
                continue
            cid, ok = _hex(buf, toks_s[cI], toks_e[cI])
            if not ok:
                continue
            if toks_e[cI] - toks_s[cI] > 4:
                f |= F_EXT
            if layout[3] >= 0:
                _, ok = _int_base(buf, toks_s[layout[3]], toks_e[layout[3]], 10)
                if not ok:
                    continue
            dd = toks_s[cd]
            if not (toks_e[cd] - dd == 2 and buf[dd] == 82 and buf[dd + 1] == 120):
                f &= ~F_RX
            if layout[7] >= 0:
                n, ok = _int_base(buf, toks_s[layout[7]], toks_e[layout[7]], 10)
                if not ok or n > 8:
                    continue
                code = n
            elif layout[6] >= 0:
                code, ok = _int_base(buf, toks_s[layout[6]], toks_e[layout[6]], 10)
                if not ok or code > 8:
                    continue
            else:
                continue
            # data: the rest of the line as hex pairs (bytearray.fromhex), spaces allowed
            got = 0
            bad = False
            if code:
                if nt < ncols:
                    continue
                for j in range(ncols - 1, nt):
                    s = toks_s[j]
                    e = toks_e[j]
                    if (e - s) % 2:
                        bad = True
                        break
                    for k in range(s, e, 2):
                        hi = _hexval(buf[k])
                        lo = _hexval(buf[k + 1])
                        if hi < 0 or lo < 0 or got >= MAX_PAYLOAD:
                            bad = True
                            break
                        data[r, got] = hi * 16 + lo
                        got += 1
                    if bad:
                        break
                if bad:
                    continue
            ts[r] = off / 1000 + start_time
            ident[r] = cid
            flags[r] = f
            dlc[r] = code
            length[r] = got
            _zero_pad(data, r, length[r])
            status[r] = FRAME
            continue
        # 1.x: fixed columns
        if version == 100:
            ci, cl, c0, tadd = 2, 3, 4, 0.0
        elif version == 101:
            ci, cl, c0, tadd = 3, 4, 5, start_time
        elif version == 103:
            ci, cl, c0, tadd = 4, 6, 7, start_time
        else:
            continue
        if nt <= cl:
            continue
        if version == 101 or version == 103:
            cdir = 2 if version == 101 else 3
            s = toks_s[cdir]
            if toks_e[cdir] - s != 2 or buf[s + 1] != 120 or (buf[s] != 82 and buf[s] != 84):
                continue
            if buf[s] != 82:
                f &= ~F_RX
        if version == 103:
            _, ok = _int_base(buf, toks_s[2], toks_e[2], 10)
            if not ok:
                continue
        off, ok = _decimal(buf, toks_s[1], toks_e[1], _POW10)
        if not ok:
            continue
        ni = toks_e[ci] - toks_s[ci]
        if version == 100 and ni == 8:
            allf = True
            for k in range(toks_s[ci], toks_e[ci]):
                if buf[k] != 70:
                    allf = False
            if allf:
                continue  # bus info line
        cid, ok = _hex(buf, toks_s[ci], toks_e[ci])
        if not ok:
            continue
        if ni > 4:
            f |= F_EXT
        code, ok = _int_base(buf, toks_s[cl], toks_e[cl], 10)
        if not ok or code > 8:
            continue
        if nt > c0 and toks_e[c0] - toks_s[c0] == 3 and buf[toks_s[c0]] == 82:
            continue  # "RTR": python decides
        if nt < c0 + code:
            continue
        bad = False
        for j in range(code):
            v, ok = _hex(buf, toks_s[c0 + j], toks_e[c0 + j])
            if not ok or v > 255:
                bad = True
                break
            data[r, j] = v
        if bad:
            continue
        ts[r] = off / 1000 + tadd
        ident[r] = cid
        flags[r] = f
        dlc[r] = code
        length[r] = code
        _zero_pad(data, r, length[r])
        status[r] = FRAME
