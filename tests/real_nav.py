"""The real navigation-message frames of the F9-class walk log (tests/data/ubx_f9p_walk), split
by the frames' own length fields, and cssrlib's decoding of them (the independent decoder the
tests compare ours against; cssrlib expects each message in its own bit packing, built here)."""

from __future__ import annotations

import struct
from functools import lru_cache
from pathlib import Path

from drivers.gnss import ubx

DATA = Path(__file__).parent / "data" / "ubx_f9p_walk"
RX_WEEK = 2381                       # GPS week of the log (RAWX)


@lru_cache(maxsize=None)
def sfrbx_frames(path: Path) -> tuple[ubx.SfrbxRaw, ...]:
    raw = path.read_bytes()
    out, pos = [], 0
    while pos < len(raw):
        assert raw[pos:pos + 4] == b"\xb5\x62\x02\x13"
        n = 8 + struct.unpack_from("<H", raw, pos + 4)[0]
        out.append(ubx.decode_sfrbx(raw[pos + 6:pos + n - 2]))
        pos += n
    return tuple(out)


def real_sfrbx(gnss_id: int, sig_id: int) -> list[ubx.SfrbxRaw]:
    """The real SFRBX records of one (gnssId, sigId), in file order."""
    return [f for f in sfrbx_frames(DATA / "gnss_1730_gal_bds_sfrbx.ubx") if (f.gnss_id, f.sig_id) == (gnss_id, sig_id)]


def be32(words) -> bytes:
    return b"".join(struct.pack(">I", w) for w in words)


def pack30(words) -> bytes:
    """The 30 low bits of each word back to back (cssrlib's and RTKLIB's BeiDou D1/D2 buffer)."""
    v = 0
    for w in words:
        v = (v << 30) | (w & 0x3FFFFFFF)
    nbits = 30 * len(words)
    nbytes = (nbits + 7) // 8
    return (v << (8 * nbytes - nbits)).to_bytes(nbytes, "big") + bytes(40)


def inav_for_cssrlib(words) -> bytes:
    """u-blox's page (odd part at bit 128) with the odd part moved to bit 120, as cssrlib's
    ``decode_gal_inav`` reads a page (multi-gnss.md section 9)."""
    b = bytearray(be32(words))
    b[15:30] = b[16:31]
    b[30] = 0
    return bytes(b)
