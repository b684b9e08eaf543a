"""CSV rows of float columns in fixed-point decimal, formatted with numpy a block at a time.

``format_rows(columns, decimals)`` gives exactly the bytes of
``"\\n".join(",".join("%.{d}f" % x ...))`` (``decimals`` 0: an integer column, ``"%d"``)
— :func:`format_rows_reference`, the plain Python path kept as the reference the tests
hold it to — at a fraction of the cost: per
column the values are scaled to integers (``x · 10^d`` rounded half to even), their digits
taken with vectorised divisions into a right-aligned character matrix, the columns joined
with commas and the padding squeezed out in one boolean index.

Exactness: ``x · 10^d`` in floating point can fall on the other side of a rounding tie
than the exact product printf rounds; such near-ties (a fraction within ``1e-9`` of .5, a
margin thousands of times the product's error), magnitudes beyond 2^49 and non-finite
values are formatted by Python's ``%`` instead, element by element. The sign is printf's:
``-0.0`` and negative values that round to zero keep their ``-``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

_PAD = 0  # byte standing for "no character" in the matrices (squeezed out)
_MINUS, _DOT, _COMMA, _NL, _ZERO = (ord(c) for c in "-.,\n0")
_EXACT_MAX = float(1 << 49)  # scaled magnitudes above this go to Python's formatting
_TIE_MARGIN = 1e-9


def format_rows_reference(columns: Sequence[np.ndarray], decimals: Sequence[int]) -> bytes:
    """The rows as Python's ``%`` formats them (one line per row, a final newline)."""
    fmt = ",".join(f"%.{d}f" if d > 0 else "%d" for d in decimals)
    if not len(columns[0]):
        return b""
    lists = [np.asarray(c).tolist() for c in columns]
    return ("\n".join(fmt % r for r in zip(*lists, strict=True)) + "\n").encode()


_LUT4 = np.array([[ord(c) for c in f"{i:04d}"] for i in range(10_000)], dtype=np.uint8)


def _scaled(x: np.ndarray, decimals: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(magnitudes: whole numbers as float64, negative, rows for Python's formatting)."""
    if decimals == 0:
        if x.dtype.kind not in "iub":
            raise TypeError("decimals 0 is for integer columns (%d)")
        ints = x.astype(np.int64)
        mag = np.abs(ints).astype(np.float64)
        return mag, ints < 0, ~(mag <= _EXACT_MAX)
    xf = np.asarray(x, dtype=np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        y = np.abs(xf) * (10.0 ** decimals)
        special = ~(y <= _EXACT_MAX)  # NaN, inf, huge
        y = np.where(special, 0.0, y)
        special |= np.abs(y - np.floor(y) - 0.5) < _TIE_MARGIN
    return np.rint(y), np.signbit(xf), special  # half to even, as printf on the exact value


def _block_width(mag: np.ndarray, decimals: int) -> tuple[int, int]:
    """(characters of the integer part at most, of the whole block): sign slot, integer
    part, point and decimals."""
    top = int(mag.max()) if mag.size else 0
    intw = max(1, len(str(top)) - decimals)
    return intw, 1 + intw + (decimals + 1 if decimals else 0)


def _digit_matrix(mag: np.ndarray, width: int) -> np.ndarray:
    """(n, width) ASCII digits of whole numbers below 2^49 (held exactly in float64), four
    at a time from a table: a division of such a number by 10^4 rounds exactly."""
    groups = -(-width // 4)
    out = np.empty((mag.size, groups * 4), np.uint8)
    m = mag
    for g in range(groups - 1, -1, -1):
        q = np.floor(m / 10_000.0)
        r = (m - q * 10_000.0).astype(np.intp)
        out[:, 4 * g:4 * g + 4] = np.take(_LUT4, r, axis=0)
        m = q
    return out[:, groups * 4 - width:]


def _fill(block: np.ndarray, mag: np.ndarray, neg: np.ndarray, decimals: int,
          intw: int) -> None:
    """Write the characters of one column into ``block`` (n, width), right-aligned."""
    digits = np.ascontiguousarray(_digit_matrix(mag, intw + decimals))
    whole = digits[:, :intw]
    # leading zeros become padding (one digit before the point stays)
    lead = np.logical_and.accumulate(whole == _ZERO, axis=1)
    lead[:, -1] = False
    np.multiply(whole, ~lead, out=whole, casting="unsafe")
    block[:, 0] = _PAD
    block[:, 1:intw + 1] = whole
    if decimals:
        block[:, intw + 1] = _DOT
        block[:, intw + 2:] = digits[:, intw:]
    rows = np.flatnonzero(neg)
    if rows.size:  # the minus just before the first digit
        block[rows, lead[rows].sum(axis=1)] = _MINUS


def _python_rows(x: np.ndarray, decimals: int, idx: np.ndarray) -> list[bytes]:
    fmt = f"%.{decimals}f" if decimals else "%d"
    return [(fmt % v).encode() for v in x[idx].tolist()]


def format_rows(columns: Sequence[np.ndarray], decimals: Sequence[int]) -> bytes:
    """The rows, one line each with a final newline, equal to
    :func:`format_rows_reference` (see the module docstring)."""
    n = len(columns[0])
    if not n:
        return b""
    prepared = []
    total = 0
    for c, d in zip(columns, decimals, strict=True):
        x = np.asarray(c)
        mag, neg, special = _scaled(x, d)
        idx = np.flatnonzero(special)
        texts = _python_rows(x, d, idx) if idx.size else []
        intw, width = _block_width(mag, d)
        width = max(width, *(len(t) for t in texts)) if texts else width
        intw = width - 1 - (d + 1 if d else 0)
        prepared.append((mag, neg, d, intw, width, idx, texts))
        total += width + 1
    mat = np.empty((n, total), np.uint8)
    col = 0
    last = len(prepared) - 1
    for i, (mag, neg, d, intw, width, idx, texts) in enumerate(prepared):
        block = mat[:, col:col + width]
        _fill(block, mag, neg, d, intw)
        for k, t in zip(idx.tolist(), texts, strict=True):
            block[k, :] = _PAD
            block[k, width - len(t):] = np.frombuffer(t, np.uint8)
        mat[:, col + width] = _COMMA if i < last else _NL
        col += width + 1
    flat = mat.ravel()
    out: bytes = flat[flat != _PAD].tobytes()
    return out
