"""A compiled scan of a CSV's bytes into numeric columns: the reader of archive-size recordings.

A recording of days of traffic is tens of millions of rows; Python's csv module reads about
half a million a second. `scan` reads the rows on every core with numba, one block of
lines per task, and parses only what it is asked for:
- a number by the exact fast path: at most 18 significant digits and 22 decimals, the
  mantissa below 2**53, so that m / 10**k is ONE correctly rounded division (Clinger
  1990): the same double as Python's float() of the text;
- a time as such a number or as ISO 8601 (`YYYY-MM-DD[T ]HH:MM[:SS[.ffffff]][Z|±HH[:MM]]`,
  without an offset: UTC), in unix s;
- a key (icao24): up to 8 bytes, lower-cased, spaces dropped, packed into a uint64;
- a flag (onground): t/T/1 true, f/F/0 false.
Everything else (an empty field, "nan", an exponent, a quoted value, a longer key, a row
with too few fields) sets the row's bit of that column in `bad`, and the caller parses those
rows again in Python: the scan is exact or it says so, never approximately right.
"""

from __future__ import annotations

import numba as nb
import numpy as np

SKIP, NUMBER, TIME, KEY, FLAG = 0, 1, 2, 3, 4
BLOCKS = 64  # tasks per file: enough for every core and for a progress bar

_POW10 = np.array([10.0**k for k in range(23)])
_COMMA, _NL, _CR, _SP, _TAB, _QUOTE = 44, 10, 13, 32, 9, 34


@nb.njit(cache=True)
def _trim(buf, i, end):
    while i < end and (buf[i] == _SP or buf[i] == _TAB):
        i += 1
    while end > i and (buf[end - 1] == _SP or buf[end - 1] == _TAB or buf[end - 1] == _CR):
        end -= 1
    return i, end


@nb.njit(cache=True)
def _number(buf, i, end):
    """(value, ok) of buf[i:end] by the exact fast path (module docstring)."""
    i, end = _trim(buf, i, end)
    neg = False
    if i < end and (buf[i] == 45 or buf[i] == 43):
        neg = buf[i] == 45
        i += 1
    m, digits, decimals, dot, any_digit = 0, 0, 0, False, False
    while i < end:
        c = buf[i]
        if 48 <= c <= 57:
            any_digit = True
            if m or c != 48:
                digits += 1
            if digits > 18:
                return 0.0, False
            m = m * 10 + (c - 48)
            decimals += dot
        elif c == 46 and not dot:
            dot = True
        else:
            return 0.0, False
        i += 1
    if not any_digit or m >= 1 << 53 or decimals > 22:
        return 0.0, False
    v = m / _POW10[decimals] if decimals else float(m)
    return (-v if neg else v), True


@nb.njit(cache=True)
def _digits(buf, i, n):
    v = 0
    for k in range(i, i + n):
        c = buf[k]
        if not 48 <= c <= 57:
            return -1
        v = v * 10 + (c - 48)
    return v


@nb.njit(cache=True)
def _iso(buf, i, end):
    """(unix s, ok) of an ISO 8601 time in buf[i:end] (module docstring)."""
    i, end = _trim(buf, i, end)
    if end - i < 16 or buf[i + 4] != 45 or buf[i + 7] != 45 or buf[i + 13] != 58:
        return 0.0, False
    if buf[i + 10] != 84 and buf[i + 10] != _SP:
        return 0.0, False
    y, mo, d, h, mi = _digits(buf, i, 4), _digits(buf, i + 5, 2), _digits(buf, i + 8, 2), _digits(buf, i + 11, 2), \
        _digits(buf, i + 14, 2)
    if min(y, mo, d, h, mi) < 0 or not (1 <= mo <= 12 and 1 <= d <= 31 and h <= 23 and mi <= 59):
        return 0.0, False
    j, s, frac, decimals = i + 16, 0, 0, 0
    if j < end and buf[j] == 58:
        s = _digits(buf, j + 1, 2) if j + 3 <= end else -1
        if not 0 <= s <= 59:
            return 0.0, False
        j += 3
        if j < end and buf[j] == 46:
            j += 1
            while j < end and 48 <= buf[j] <= 57:
                if decimals == 6:
                    return 0.0, False
                frac, decimals, j = frac * 10 + (buf[j] - 48), decimals + 1, j + 1
    offset = 0
    if j < end and buf[j] == 90:  # Z
        j += 1
    elif j < end and (buf[j] == 43 or buf[j] == 45):
        sign = 1 if buf[j] == 43 else -1
        oh = _digits(buf, j + 1, 2) if j + 3 <= end else -1
        j += 3
        om = 0
        if j < end and buf[j] == 58:
            j += 1
        if j + 2 <= end:
            om = _digits(buf, j, 2)
            j += 2
        if oh < 0 or om < 0:
            return 0.0, False
        offset = sign * (oh * 3600 + om * 60)
    if j != end:
        return 0.0, False
    # days since 1970-01-01 of a proleptic Gregorian date (Hinnant's days_from_civil)
    yy = y - (mo <= 2)
    era = yy // 400
    yoe = yy - era * 400
    doy = (153 * (mo + (-3 if mo > 2 else 9)) + 2) // 5 + d - 1
    days = era * 146097 + yoe * 365 + yoe // 4 - yoe // 100 + doy - 719468
    whole = days * 86400 + h * 3600 + mi * 60 + s - offset
    # one rounding, as datetime.timestamp(): (whole s * 10**k + fraction) / 10**k
    return (whole * 10**decimals + frac) / _POW10[decimals], True


@nb.njit(cache=True)
def _field_end(buf, i, hi):
    """End of the field starting at i (a quoted field may hold commas)."""
    quoted = False
    while i < hi:
        c = buf[i]
        if c == _QUOTE:
            quoted = not quoted
        elif not quoted and (c == _COMMA or c == _NL):
            return i
        i += 1
    return i


@nb.njit(cache=True)
def _rows_in(buf, lo, hi):
    """Non-blank lines in buf[lo:hi] (a blank line is no row, as for Python's csv)."""
    n, blank = 0, True
    for i in range(lo, hi):
        c = buf[i]
        if c == _NL:
            n += not blank
            blank = True
        elif c != _CR:
            blank = False
    return n + (not blank)


@nb.njit(cache=True, parallel=True)
def _count(buf, lo, hi):
    out = np.zeros(len(lo), np.int64)
    for b in nb.prange(len(lo)):
        out[b] = _rows_in(buf, lo[b], hi[b])
    return out


@nb.njit(cache=True, parallel=True)
def _parse(buf, lo, hi, first_row, kinds, slot, values, bad, key, line):
    for b in nb.prange(len(lo)):
        i, r, end = lo[b], first_row[b], hi[b]
        while i < end:
            if buf[i] == _NL or (buf[i] == _CR and i + 1 < end and buf[i + 1] == _NL):
                i += 1 if buf[i] == _NL else 2
                continue
            line[r] = i
            flags = np.uint32(0)
            col = 0
            while True:
                j = _field_end(buf, i, end)
                if col < len(kinds):
                    kind, k = kinds[col], slot[col]
                    if kind == NUMBER or kind == TIME:
                        v, ok = _number(buf, i, j)
                        if not ok and kind == TIME:
                            v, ok = _iso(buf, i, j)
                        values[r, k] = v
                        if not ok:
                            flags |= np.uint32(1) << np.uint32(k)
                    elif kind == FLAG:
                        a, z = _trim(buf, i, j)
                        c = buf[a] if a < z else 0
                        values[r, k] = 1.0 if c in (116, 84, 49) else 0.0
                        if z - a < 1 or c not in (116, 84, 49, 102, 70, 48):
                            flags |= np.uint32(1) << np.uint32(k)
                    elif kind == KEY:
                        a, z = _trim(buf, i, j)
                        h, n = np.uint64(0), 0
                        for q in range(a, z):
                            c = buf[q]
                            if c == _SP:
                                continue
                            if c == _QUOTE:
                                n = 9  # quoted: Python's parse
                                break
                            if 65 <= c <= 90:
                                c += 32
                            h = (h << np.uint64(8)) | np.uint64(c)
                            n += 1
                        key[r] = h if 0 < n <= 8 and h < np.uint64(1) << np.uint64(63) else np.uint64(0)
                col += 1
                if j >= end or buf[j] == _NL:
                    i = j + 1
                    break
                i = j + 1
            for c in range(col, len(kinds)):  # a short row: the columns it lacks
                if kinds[c] != SKIP:
                    if kinds[c] == KEY:
                        key[r] = np.uint64(0)
                    else:
                        flags |= np.uint32(1) << np.uint32(slot[c])
            bad[r] = flags
            r += 1


def scan(buf: np.ndarray, start: int, kinds: np.ndarray, slot: np.ndarray, n_values: int, progress=None):
    """Parse the rows of buf[start:] (uint8, from after the header line).

    kinds: (n_columns,) SKIP/NUMBER/TIME/KEY/FLAG per column of the header; slot: the
    column of `values` each NUMBER/TIME/FLAG column goes to. Returns values (R, n_values)
    float64, bad (R,) uint32 (bit k: values[:, k] of that row needs Python's parse), key
    (R,) uint64 (0: the key needs Python's parse) and line (R,) int64, where each row's
    text starts in buf. `progress(done, total)` after each group of blocks.
    """
    n = len(buf)
    cuts = [start]
    for b in range(1, BLOCKS):
        at = max(start + (n - start) * b // BLOCKS, cuts[-1])
        nl = np.flatnonzero(buf[at : at + (1 << 20)] == _NL)  # lines are short: a newline within 1 MiB
        cuts.append(min(at + int(nl[0]) + 1, n) if len(nl) else cuts[-1])
    cuts.append(n)
    lo, hi = np.array(cuts[:-1], np.int64), np.array(cuts[1:], np.int64)
    rows = _count(buf, lo, hi)
    first = np.concatenate([[0], np.cumsum(rows)[:-1]])
    total = int(rows.sum())
    values = np.empty((total, n_values))
    bad = np.zeros(total, np.uint32)
    key = np.zeros(total, np.uint64)
    line = np.zeros(total, np.int64)
    group = max(1, nb.get_num_threads()) * 4
    for g in range(0, BLOCKS, group):
        s = slice(g, g + group)
        _parse(buf, lo[s], hi[s], first[s], kinds, slot, values, bad, key, line)
        if progress:
            progress(min(g + group, BLOCKS), BLOCKS)
    return values, bad, key, line


@nb.njit(cache=True)
def first_seen_ids(key):
    """(ids (R,) int64, first (A,) int64): each key's index in order of first appearance
    (an open-addressing hash table), and the row where each first appears."""
    size = 1
    while size < 2 * len(key) + 2:
        size *= 2
    table = np.full(size, -1, np.int64)
    ids = np.empty(len(key), np.int64)
    first = np.empty(len(key), np.int64)
    n = 0
    for r in range(len(key)):
        k = key[r]
        h = (k * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(32)
        s = np.int64(h & np.uint64(size - 1))
        while True:
            t = table[s]
            if t < 0:
                table[s] = n
                first[n] = r
                ids[r] = n
                n += 1
                break
            if key[first[t]] == k:
                ids[r] = t
                break
            s = (s + 1) & (size - 1)
    return ids, first[:n].copy()


def unpack_key(k: int) -> str:
    """The text of a packed key."""
    return int(k).to_bytes(8, "big").lstrip(b"\0").decode("latin-1")
