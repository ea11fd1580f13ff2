"""Fields of a navigation message held as one big-endian bit string (a Python ``int``).

The Galileo I/NAV and BeiDou D1/D2/B-CNAV1 decoders keep a page or subframe as an integer of a
known length ``total`` (bits); bit 0 is its first transmitted (most significant) bit, as in the
ICD tables and in the 0-based offsets of RTKLIB and cssrlib. A field is one or more parts
``(pos, n)`` (a BeiDou field is often split over two words), most significant part first.

A layout is a table of ``(name, parts, signed)`` rows; :func:`unpack` reads all its fields,
:func:`pack` writes them back (ValueError when a value does not fit).
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

Parts = Sequence[tuple[int, int]]
Layout = Sequence[tuple[str, Parts, bool]]


def get(v: int, total: int, pos: int, n: int) -> int:
    """Unsigned ``n`` bits from bit ``pos`` (0 = first) of the ``total``-bit string ``v``."""
    return (v >> (total - pos - n)) & ((1 << n) - 1)


def put(v: int, total: int, pos: int, n: int, x: int) -> int:
    """``v`` with bits ``pos .. pos+n-1`` replaced by the unsigned ``x`` (masked to n bits)."""
    shift = total - pos - n
    mask = ((1 << n) - 1) << shift
    return (v & ~mask) | ((x << shift) & mask)


def width(parts: Parts) -> int:
    return sum(n for _, n in parts)


def get_field(v: int, total: int, parts: Parts, signed: bool) -> int:
    """The value of a (possibly split) field, two's complement when ``signed``."""
    x = 0
    for pos, n in parts:
        x = (x << n) | get(v, total, pos, n)
    w = width(parts)
    if signed and x >> (w - 1):
        x -= 1 << w
    return x


def put_field(v: int, total: int, parts: Parts, signed: bool, x: int, name: str = "field") -> int:
    """``v`` with the field written; ValueError if ``x`` does not fit its width."""
    w = width(parts)
    lo, hi = (-(1 << (w - 1)), 1 << (w - 1)) if signed else (0, 1 << w)
    if not (isinstance(x, int) and lo <= x < hi):
        raise ValueError(f"{name} = {x!r} does not fit {w} {'signed' if signed else 'unsigned'} bits")
    x &= (1 << w) - 1
    left = w
    for pos, n in parts:
        left -= n
        v = put(v, total, pos, n, x >> left)
    return v


def unpack(v: int, total: int, layout: Layout) -> dict[str, int]:
    """Every field of ``layout`` read from ``v``."""
    return {name: get_field(v, total, parts, signed) for name, parts, signed in layout}


def pack(fields: Mapping[str, int], total: int, layout: Layout, v: int = 0) -> int:
    """``v`` with every field of ``layout`` written from ``fields`` (missing names: 0)."""
    for name, parts, signed in layout:
        v = put_field(v, total, parts, signed, fields.get(name, 0), name)
    return v


def covered(layout: Layout) -> set[int]:
    """The bit positions a layout's fields occupy (to check a table for overlaps and gaps)."""
    out: set[int] = set()
    for _, parts, _ in layout:
        for pos, n in parts:
            out.update(range(pos, pos + n))
    return out


def concat(words: Iterable[int], bits_per_word: int) -> int:
    """Words (most significant first) of ``bits_per_word`` bits each as one bit string."""
    v = 0
    for w in words:
        v = (v << bits_per_word) | (w & ((1 << bits_per_word) - 1))
    return v


def split(v: int, total: int, bits_per_word: int) -> list[int]:
    """Inverse of :func:`concat`: ``total // bits_per_word`` words."""
    n = total // bits_per_word
    mask = (1 << bits_per_word) - 1
    return [(v >> (bits_per_word * (n - 1 - k))) & mask for k in range(n)]
