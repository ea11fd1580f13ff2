"""The UBX message tables (drivers.gnss.ubx.messages) against pyubx2's, and the payloads pyubx2
writes for us against the wire layouts of the interface descriptions."""

from __future__ import annotations

import struct

import pytest
from pyubx2.ubxtypes_core import UBX_MSGIDS
from pyubx2.ubxtypes_get import UBX_PAYLOADS_GET

from drivers.gnss import ubx
from drivers.gnss.ubx import messages as M


def test_identities_are_pyubx2s():
    for name, (cls, mid) in M.MSGIDS.items():
        assert UBX_MSGIDS[bytes((cls, mid))] == name


def _pyubx2_offsets(definition: dict) -> tuple[dict[str, tuple[int, int]], int]:
    """ICD name -> (offset, size) of the fixed part of a pyubx2 payload definition, and its size.
    A bitfield (``name_bit``) counts as its container; a repeating group ends the fixed part."""
    out, offset = {}, 0
    for name, tp in definition.items():
        if isinstance(tp, tuple) and isinstance(tp[1], dict) and isinstance(tp[0], str) and not tp[0][1:].isdigit():
            break                                           # ("numMeas", {...}): a repeating group
        code = tp[0] if isinstance(tp, tuple) else tp
        size = int(code[1:])
        out[name.removesuffix("_bit")] = (offset, size)
        offset += size
    return out, offset


def _our_offsets(layout) -> tuple[dict[str, tuple[int, int]], int]:
    out, offset = {}, 0
    for _, tp, icd in layout:
        size = int(tp[1:])
        out[icd] = (offset, size)
        offset += size
    return out, offset


@pytest.mark.parametrize("identity, layout, group", [
    ("RXM-RAWX", M.RAWX_HEAD, "meas_grp"), ("RXM-SFRBX", M.SFRBX_HEAD, None), ("NAV-PVT", M.NAV_PVT, None),
    ("AID-EPH", M.AID_EPH_HEAD, None), ("ACK-ACK", M.ACK, None)])
def test_layouts_agree_with_pyubx2_field_by_field(identity, layout, group):
    theirs, their_size = _pyubx2_offsets(UBX_PAYLOADS_GET[identity])
    ours, our_size = _our_offsets(layout)
    assert our_size == their_size == M.struct_of(layout).size
    shared = [n for n in ours if n in theirs and not n.startswith("reserved")]
    assert len(shared) >= len(ours) - 2
    for name in shared:
        assert ours[name] == theirs[name], name
    if group:
        g_theirs, g_size = _pyubx2_offsets(UBX_PAYLOADS_GET[identity][group][1])
        g_ours, g_our_size = _our_offsets(M.RAWX_MEAS)
        assert g_our_size == g_size == M.RAWX_MEAS_STRUCT.size
        assert all(g_ours[n] == g_theirs[n] for n in g_ours if not n.startswith("reserved"))


def _frame(cls: int, mid: int, payload: bytes) -> bytes:
    """A frame built by hand from the interface description (Fletcher-8 written out)."""
    body = bytes((cls, mid)) + struct.pack("<H", len(payload)) + payload
    a = b = 0
    for x in body:
        a = (a + x) % 256
        b = (b + a) % 256
    return b"\xb5\x62" + body + bytes((a, b))


def test_what_pyubx2_writes_is_the_wire_layout():
    assert ubx.encode_ack(0x06, 0x8A, True) == _frame(0x05, 0x01, b"\x06\x8a")
    assert ubx.encode_ack(0x06, 0x01, False) == _frame(0x05, 0x00, b"\x06\x01")
    r = ubx.SfrbxRaw(gnss_id=0, sv_id=23, sig_id=0, freq_id=0, chn=7, version=2,
                     words=tuple(range(0x22C00000, 0x22C0000A)), reserved=0)
    assert ubx.encode_sfrbx(r) == _frame(0x02, 0x13, bytes((0, 23, 0, 0, 10, 7, 2, 0))
                                         + struct.pack("<10I", *r.words))
    assert ubx.decode_sfrbx(ubx.encode_sfrbx(r)[6:-2]) == r
    rate = ubx.config.legacy_commands(1000)[0][1]
    assert rate == _frame(0x06, 0x08, struct.pack("<HHH", 1000, 1, 1))      # measRate, navRate, timeRef
    words = tuple(range(1, 25))
    payload = struct.pack("<II24I", 7, 0x1234, *words)
    assert ubx.decode_aid_eph(payload) == ubx.AidEphRaw(7, 0x1234, words)
    assert ubx.decode_aid_eph(payload[:8]) == ubx.AidEphRaw(7, 0x1234)
    assert ubx.decode_ack(0x01, b"\x06\x8a", 5) == ubx.UbxAck(0x06, 0x8A, True, 5)


@pytest.mark.parametrize("call", [lambda: ubx.decode_sfrbx(bytes(7)), lambda: ubx.decode_sfrbx(bytes(8 + 3)),
                                  lambda: ubx.decode_aid_eph(bytes(9)), lambda: ubx.decode_ack(0x01, b"\x06"),
                                  lambda: ubx.decode_ack(0x02, b"\x06\x01")])
def test_decoders_refuse_impossible_payloads_with_value_error(call):
    with pytest.raises(ValueError):
        call()
