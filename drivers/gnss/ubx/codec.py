"""UBX payloads <-> raw records (``records``), and raw records <-> the typed frames of ``core.frames``.

Each payload is read and written by the engine that ``messages`` names for it: ``struct`` on
the layout tables there (RXM-RAWX, NAV-PVT, the AID-EPH answer and polls), or pyubx2
(``UBXMessage(cls, id, GET, payload=...)`` to read, ``UBXMessage(..., **fields).serialize()``
to write: RXM-SFRBX, ACK-ACK/NAK, and AID-EPH to read). Either way ``decode_x(payload of
encode_x(r)) == r`` and a real frame decoded and encoded again gives the same bytes. A decoder
raises ``ValueError`` for a payload that cannot be its message.

AID-EPH (0x0B 0x31, u-blox 6/7/8; the answer to the poll the u-blox 8 configuration sends,
:func:`aid_eph_poll`). Layout (u-blox 8 / M8 receiver description, UBX-13003221, UBX-AID-EPH;
the same as pyubx2 1.4.0 ``ubxtypes_get``/``ubxtypes_set`` "AID-EPH" and ``ubxtypes_poll``
"AID-EPH", and ROS ublox_msgs AidEPH.msg): ``svid`` U4, ``how`` U4 (hand-over word of the
first subframe; 0: no ephemeris follows), then optionally SF1D0..SF1D7, SF2D0..SF2D7,
SF3D0..SF3D7, U4 each: words 3..10 of subframes 1-3 with the parity removed, the 24 data bits
in bits 23..0 (bits 31..24 ignored); the TOW count in them is not valid and the week in
subframe 1 is already the week of toe. Poll: empty payload (all SVs, one AID-EPH each) or one
byte ``svid``. The fields are decoded by :func:`drivers.gnss.lnav.ephemeris_from_data_words`
(the LNAV decoder on rebuilt words). u-blox 9 has no AID-EPH (its MGA-DBD dump is opaque).

:func:`rawx_from_epoch` and :func:`nav_pvt_from_position` make records from typed frames for
the simulator; :func:`position_from_nav_pvt` and :func:`ephemeris_from_aid_eph` are the
parser's way back.
"""

from __future__ import annotations

import math
import struct

from pyubx2 import GET, UBXMessage
from pyubx2.exceptions import UBXMessageError, UBXParseError, UBXTypeError

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from core.geodesy import ecef_to_geodetic, geodetic_to_ecef
from core.gnss.signals import is_beidou_geo
from drivers.gnss.lnav import LnavError, data_words, ephemeris_from_data_words
from drivers.gnss.ubx.framing import encode_frame
from drivers.gnss.ubx.messages import (
    ACK_STRUCT, AID_EPH_HEAD_STRUCT, AID_EPH_LENGTHS, AID_EPH_WORDS, AID_EPH_WORDS_STRUCT, CLS_ACK,
    CLS_AID, CLS_NAV, CLS_RXM, CP_STD_INVALID, GLONASS_FREQ_ID_OFFSET, ID_ACK_ACK, ID_ACK_NAK,
    ID_AID_EPH, ID_NAV_PVT, ID_RXM_RAWX, ID_RXM_SFRBX, LOCKTIME_MAX_MS, NAV_PVT, NAV_PVT_LEN,
    NAV_PVT_STRUCT, RAWX_HEAD_STRUCT, RAWX_IDS, RAWX_MEAS_STRUCT, SFRBX_HEAD_STRUCT)
from drivers.gnss.ubx.records import AidEphRaw, NavPvtRaw, RawxMeas, RawxRaw, SfrbxRaw, UbxAck

_NAV_PVT_FIELDS = tuple(name for name, _, _ in NAV_PVT)
_AID_EPH_WORD_NAMES = tuple(f"sf{s}d{d}_01" for s in (1, 2, 3) for d in range(1, 9))   # pyubx2's
_PYUBX2_ERRORS = (UBXMessageError, UBXParseError, UBXTypeError, struct.error)


def _pyubx2_read(cls: int, msg_id: int, payload: bytes | memoryview) -> UBXMessage:
    """pyubx2's reading of one payload (already framed and checksummed by ``framing``)."""
    try:
        return UBXMessage(bytes((cls,)), bytes((msg_id,)), GET, payload=bytes(payload))
    except _PYUBX2_ERRORS as e:
        raise ValueError(f"UBX 0x{cls:02X} 0x{msg_id:02X}: {e}") from None


# ---- RXM-RAWX (struct) ---------------------------------------------------------------------

def decode_rawx(payload: bytes | memoryview) -> RawxRaw:
    n_total = len(payload)
    if n_total < RAWX_HEAD_STRUCT.size:
        raise ValueError(f"RAWX payload of {n_total} bytes")
    tow, week, leap, num, rec, ver, res = RAWX_HEAD_STRUCT.unpack_from(payload, 0)
    if n_total != RAWX_HEAD_STRUCT.size + RAWX_MEAS_STRUCT.size * num:
        raise ValueError(f"RAWX payload of {n_total} bytes for {num} measurements")
    meas = tuple(RawxMeas(*m) for m in RAWX_MEAS_STRUCT.iter_unpack(payload[RAWX_HEAD_STRUCT.size:]))
    return RawxRaw(tow, week, leap, rec, ver, meas, bytes(res))


def rawx_payload(r: RawxRaw) -> bytes:
    out = [RAWX_HEAD_STRUCT.pack(r.rcv_tow_s, r.week, r.leap_s, len(r.meas), r.rec_stat, r.version, r.reserved)]
    for m in r.meas:
        out.append(RAWX_MEAS_STRUCT.pack(m.pr_m, m.cp_cyc, m.do_hz, m.gnss_id, m.sv_id, m.sig_id, m.freq_id,
                                         m.locktime_ms, m.cno_dbhz, m.pr_std, m.cp_std, m.do_std,
                                         m.trk_stat, m.reserved))
    return b"".join(out)


def encode_rawx(r: RawxRaw) -> bytes:
    return encode_frame(CLS_RXM, ID_RXM_RAWX, rawx_payload(r))


# ---- RXM-SFRBX (pyubx2) --------------------------------------------------------------------

def decode_sfrbx(payload: bytes | memoryview) -> SfrbxRaw:
    if len(payload) < SFRBX_HEAD_STRUCT.size:
        raise ValueError(f"SFRBX payload of {len(payload)} bytes")
    num = payload[4]
    if len(payload) != SFRBX_HEAD_STRUCT.size + 4 * num:
        raise ValueError(f"SFRBX payload of {len(payload)} bytes for {num} words")
    m = _pyubx2_read(CLS_RXM, ID_RXM_SFRBX, payload)
    words = tuple(getattr(m, f"dwrd_{k:02d}") for k in range(1, num + 1))
    return SfrbxRaw(m.gnssId, m.svId, m.sigId, m.freqId, m.chn, m.version, words, m.reserved0)


def encode_sfrbx(r: SfrbxRaw) -> bytes:
    words = {f"dwrd_{k:02d}": w for k, w in enumerate(r.words, 1)}
    return UBXMessage("RXM", "RXM-SFRBX", GET, gnssId=r.gnss_id, svId=r.sv_id, sigId=r.sig_id,
                      freqId=r.freq_id, numWords=len(r.words), chn=r.chn, version=r.version,
                      reserved0=r.reserved, **words).serialize()


# ---- NAV-PVT (struct) ----------------------------------------------------------------------

def decode_nav_pvt(payload: bytes | memoryview) -> NavPvtRaw:
    if len(payload) != NAV_PVT_LEN:
        raise ValueError(f"NAV-PVT payload of {len(payload)} bytes, expected {NAV_PVT_LEN}")
    return NavPvtRaw(*NAV_PVT_STRUCT.unpack(payload))


def encode_nav_pvt(r: NavPvtRaw) -> bytes:
    return encode_frame(CLS_NAV, ID_NAV_PVT, NAV_PVT_STRUCT.pack(*(getattr(r, f) for f in _NAV_PVT_FIELDS)))


# ---- ACK-ACK / ACK-NAK (pyubx2) ------------------------------------------------------------

def decode_ack(msg_id: int, payload: bytes | memoryview, t_rx_ns: int = 0) -> UbxAck:
    if msg_id not in (ID_ACK_ACK, ID_ACK_NAK) or len(payload) != ACK_STRUCT.size:
        raise ValueError(f"ACK 0x{msg_id:02X} payload of {len(payload)} bytes")
    m = _pyubx2_read(CLS_ACK, msg_id, payload)
    return UbxAck(m.clsID, m.msgID, msg_id == ID_ACK_ACK, t_rx_ns)


def encode_ack(cls: int, msg_id: int, ack: bool = True) -> bytes:
    return UBXMessage("ACK", "ACK-ACK" if ack else "ACK-NAK", GET, clsID=cls, msgID=msg_id).serialize()


# ---- AID-EPH (read: pyubx2; write: struct) --------------------------------------------------

def decode_aid_eph(payload: bytes | memoryview) -> AidEphRaw:
    if len(payload) not in AID_EPH_LENGTHS:
        raise ValueError(f"AID-EPH payload of {len(payload)} bytes, expected 8 or 104")
    m = _pyubx2_read(CLS_AID, ID_AID_EPH, payload)
    words = tuple(getattr(m, name) for name in _AID_EPH_WORD_NAMES) if len(payload) > 8 else ()
    return AidEphRaw(m.svid, m.how, words)


def encode_aid_eph(r: AidEphRaw) -> bytes:
    if len(r.words) not in (0, AID_EPH_WORDS):
        raise ValueError(f"AID-EPH with {len(r.words)} words, expected 0 or {AID_EPH_WORDS}")
    payload = AID_EPH_HEAD_STRUCT.pack(r.svid, r.how) + (AID_EPH_WORDS_STRUCT.pack(*r.words) if r.words else b"")
    return encode_frame(CLS_AID, ID_AID_EPH, payload)


def aid_eph_poll(svid: int | None = None) -> bytes:
    """The AID-EPH poll: all SVs (None) or one (1-byte payload)."""
    return encode_frame(CLS_AID, ID_AID_EPH, b"" if svid is None else struct.pack("<B", svid))


def decode_aid_eph_poll(payload: bytes | memoryview) -> int | None:
    """The SV a poll asks for (None: all); ValueError if ``payload`` is not a poll."""
    if len(payload) == 0:
        return None
    if len(payload) == 1:
        return payload[0]
    raise ValueError(f"AID-EPH poll of {len(payload)} bytes")


def aid_eph_from_ephemeris(eph: KeplerEphemeris, tow_count: int = 0) -> AidEphRaw:
    """What a u-blox 8 answers for an SV whose ephemeris is ``eph``."""
    how, words = data_words(eph, tow_count)
    return AidEphRaw(eph.prn, how, tuple(w for sf in words for w in sf))


def ephemeris_from_aid_eph(r: AidEphRaw, ref_week: int | None = None, t_rx_ns: int = 0) -> KeplerEphemeris | None:
    """KeplerEphemeris of an AID-EPH, None when it carries none; LnavError for bad content."""
    if r.how == 0 or not r.words:
        return None
    if not 1 <= r.svid <= 32:
        raise LnavError("lnav_values", f"AID-EPH svid {r.svid}")
    return ephemeris_from_data_words(r.svid, [r.words[0:8], r.words[8:16], r.words[16:24]],
                                     ref_week, t_rx_ns)


# ---- typed frames <-> raw records ----------------------------------------------------------

def _std_index_pow2(std: float, unit: float) -> int:
    """Index n of std = unit * 2^n (nearest, 0..15); NaN -> 15."""
    if not math.isfinite(std) or std <= 0.0:
        return 15
    return max(0, min(15, int(round(math.log2(std / unit)))))


def rawx_from_epoch(epoch: GnssEpoch, leap_s: int = 18, version: int = 1) -> RawxRaw:
    """The RAWX record a u-blox 9 would send for ``epoch`` (its signals of ``messages.RAWX_IDS``:
    GPS/QZSS L1 C/A, Galileo E1 C/B, BeiDou B1I (sigId 1 for a GEO) or B1C, GLONASS L1OF with
    freqId = channel + 7; ValueError for any other signal).

    Quantisation on the wire: Doppler float32, C/N0 1 dBHz, lock time 1 ms (saturating at
    64.5 s), standard deviations to their 4-bit grids. A slip is expressed the receiver's way,
    by the lock time: the caller restarts ``lock_time_s`` at a slip.
    """
    meas = []
    for s in epoch.sats:
        try:
            gnss_id, sig_id = RAWX_IDS[(s.system, s.signal)]
        except KeyError:
            raise ValueError(f"{s.sv}: no u-blox signal for {s.system} {s.signal}") from None
        if s.system == "C" and s.signal == "2I" and is_beidou_geo("C", s.prn):
            sig_id = 1
        freq_id = 0 if s.system != "R" else s.glonass_k + GLONASS_FREQ_ID_OFFSET
        trk = ((1 if s.pr_valid else 0) | (2 if s.cp_valid else 0)
               | (4 if s.half_cycle_resolved else 0))
        lock = 0 if not math.isfinite(s.lock_time_s) else min(LOCKTIME_MAX_MS, int(round(s.lock_time_s * 1000.0)))
        cp_std = CP_STD_INVALID if not math.isfinite(s.cp_std_cyc) else max(0, min(14, int(round(s.cp_std_cyc / 0.004))))
        meas.append(RawxMeas(
            pr_m=s.pseudorange_m if s.pr_valid and math.isfinite(s.pseudorange_m) else 0.0,
            cp_cyc=s.carrier_phase_cyc if s.cp_valid and math.isfinite(s.carrier_phase_cyc) else 0.0,
            do_hz=s.doppler_hz if math.isfinite(s.doppler_hz) else 0.0,
            gnss_id=gnss_id, sv_id=s.prn, sig_id=sig_id, freq_id=freq_id, locktime_ms=lock,
            cno_dbhz=0 if not math.isfinite(s.cn0_dbhz) else max(0, min(255, int(round(s.cn0_dbhz)))),
            pr_std=_std_index_pow2(s.pr_std_m, 0.01), cp_std=cp_std,
            do_std=_std_index_pow2(s.doppler_std_hz, 0.002), trk_stat=trk))
    return RawxRaw(rcv_tow_s=epoch.tow_s, week=epoch.gps_week, leap_s=leap_s,
                   rec_stat=1 | (2 if epoch.clock_reset else 0), version=version, meas=tuple(meas))


def nav_pvt_from_position(pos: ReceiverPosition, week: int, fix_type: int = 3, num_sv: int = 8,
                          h_acc_mm: int = 2500, v_acc_mm: int = 4000) -> NavPvtRaw:
    """A NAV-PVT record for ``pos`` (lat/lon rounded to 1e-7 deg, height to 1 mm; UTC fields 0)."""
    lat, lon, h = ecef_to_geodetic(pos.ecef_m)
    return NavPvtRaw(
        itow_ms=int(round(pos.tow_s * 1000.0)) % int(SECONDS_PER_WEEK * 1000), year=0, month=0, day=0,
        hour=0, minute=0, second=0, valid=0, t_acc_ns=50, nano_ns=0, fix_type=fix_type,
        flags=1, flags2=0, num_sv=num_sv,
        lon_1e7deg=int(round(math.degrees(lon) * 1e7)), lat_1e7deg=int(round(math.degrees(lat) * 1e7)),
        height_mm=int(round(h * 1000.0)), hmsl_mm=int(round(h * 1000.0)),
        h_acc_mm=h_acc_mm, v_acc_mm=v_acc_mm, vel_n_mmps=0, vel_e_mmps=0, vel_d_mmps=0,
        g_speed_mmps=0, head_mot_1e5deg=0, s_acc_mmps=100, head_acc_1e5deg=18000000,
        p_dop_001=150, flags3=0, reserved=b"\x00" * 4, head_veh_1e5deg=0, mag_dec_001deg=0,
        mag_acc_001deg=0)


def position_from_nav_pvt(r: NavPvtRaw, receiver_id: str, t_rx_ns: int = 0) -> ReceiverPosition:
    """ECEF from lat/lon/ellipsoidal height; NAV-PVT has no clock bias (NaN)."""
    xyz = geodetic_to_ecef(math.radians(r.lat_1e7deg * 1e-7), math.radians(r.lon_1e7deg * 1e-7),
                           r.height_mm * 1e-3)
    return ReceiverPosition(receiver_id=receiver_id, tow_s=r.itow_ms * 1e-3,
                            ecef_m=(float(xyz[0]), float(xyz[1]), float(xyz[2])), t_rx_ns=t_rx_ns)
