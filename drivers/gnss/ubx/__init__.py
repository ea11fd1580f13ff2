"""u-blox UBX: incremental parser and exact encoders for RXM-RAWX, RXM-SFRBX, NAV-PVT and ACK.

Facts: ../shared/reference/device-formats.md section 1 (frame, RAWX and SFRBX tables); NAV-PVT
(0x01 0x07, 92 bytes, u-blox 8 and 9) per the u-blox interface descriptions (the same layout as
pyubx2's "NAV-PVT", which the tests use as an independent decoder of the real log).

Frame: ``B5 62 | class | id | length U2 LE (payload only) | payload | CK_A CK_B``; the checksum
is the 8-bit Fletcher sum over class .. payload. Every field is little-endian.

Parser (:class:`UbxParser`, the ``drivers.parser.FrameParser`` interface). Bytes are scanned
for the sync pair with ``bytes.find``. A candidate is rejected (counted, then the scan restarts
one byte after its sync, so a good frame that starts inside it is still found) when its class
is not a UBX class, its length exceeds :data:`MAX_PAYLOAD` or does not fit the layout of a
message decoded here (checked before waiting for the payload), or its checksum fails. A false
sync of another message with a large length holds back the frames behind it until that many
bytes have arrived (at most 8 KiB), never loses them.
Frames out:

* RXM-RAWX -> :class:`core.frames.GnssEpoch` with the GPS L1 C/A signals only (gnssId 0,
  sigId 0; an epoch with no such signal is still issued). pr/cp values whose valid bit is clear
  are NaN with ``pr_valid``/``cp_valid`` False. Standard deviations: pr 0.01 * 2^n m, cp
  0.004 * n cycles (n = 15: invalid -> NaN), Doppler 0.002 * 2^n Hz. ``lock_time_s`` is the
  locktime counter (ms, saturating at 64.5 s). ``half_cycle_resolved`` is trkStat bit 2.
  ``slip`` (loss of lock since the last epoch) is derived, RAWX has no such flag: it is set when
  the lock time is shorter than the time since this PRN last had a valid phase (the counter
  restarted in between), or when the subHalfCyc bit changed under continued lock (the
  receiver moved the phase by half a cycle; a change of halfCyc alone moves nothing). The
  first valid phase of a PRN is no slip.
* RXM-SFRBX (GPS L1 C/A) -> subframes into :class:`drivers.gnss.lnav.LnavAssembler` ->
  :class:`core.frames.GpsEphemeris` when a set is complete; the full week comes from the
  latest RAWX week of the same stream (before any RAWX: the 2019-2038 roll-over era). The
  subframes of other signals (GPS CNAV has the same gnssId, told apart by sigId) and systems
  are counted and dropped.
* NAV-PVT with gnssFixOK and a 2D/3D fix -> :class:`core.frames.ReceiverPosition` (ECEF from
  lat/lon/ellipsoidal height; NAV-PVT has no clock bias -> NaN).
* ACK-ACK / ACK-NAK -> :class:`UbxAck`; while a configuration runs they go to its reply
  queue instead (``parser.replies``, see :mod:`drivers.gnss.replies`).
* AID-EPH (0x0B 0x31, u-blox 6/7/8; the answer to the poll the u-blox 8 configuration sends,
  :func:`aid_eph_poll`) -> :class:`core.frames.GpsEphemeris` (counted ``aid_eph``; an SV
  without ephemeris, ``how`` = 0 or the 8-byte form, is counted ``aid_eph_empty``).
  Layout (u-blox 8 / M8 receiver description, UBX-13003221, UBX-AID-EPH; the same as
  pyubx2 1.4.0 ``ubxtypes_get``/``ubxtypes_set`` "AID-EPH" and ``ubxtypes_poll`` "AID-EPH",
  and ROS ublox_msgs AidEPH.msg): ``svid`` U4, ``how`` U4 (hand-over word of the first
  subframe; 0: no ephemeris follows), then optionally SF1D0..SF1D7, SF2D0..SF2D7,
  SF3D0..SF3D7, U4 each: words 3..10 of subframes 1-3 with the parity removed, the 24 data
  bits in bits 23..0 (bits 31..24 ignored); the TOW count in them is not valid and the week in
  subframe 1 is already the week of toe. Poll: empty payload (all SVs, one AID-EPH each) or
  one byte ``svid``. The fields are decoded by :func:`drivers.gnss.lnav.ephemeris_from_data_words`
  (the LNAV decoder on rebuilt words). u-blox 9 has no AID-EPH (its MGA-DBD dump is opaque).

Other well-formed UBX messages are counted (``other_messages``) and dropped. NMEA sentences
between frames (a u-blox port usually carries both) are recognised and counted (``nmea``,
:mod:`drivers.gnss.nmea_scan`), so ``skipped_bytes`` counts only bytes that are neither.

Encoders build payloads with ``struct`` from raw records (:class:`RawxRaw`, :class:`SfrbxRaw`,
:class:`NavPvtRaw`), so ``decode_x(payload(encode_x(r))) == r`` and the bytes are exact;
:func:`rawx_from_epoch` and :func:`nav_pvt_from_position` make those records from typed frames
for the simulator.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, ReceiverPosition, SatObservation
from core.geodesy import ecef_to_geodetic, geodetic_to_ecef
from drivers.gnss import nmea_scan
from drivers.gnss.replies import CONFIG_COUNTERS, start_configuration
from drivers.gnss.lnav import LnavAssembler, LnavError, data_words, ephemeris_from_data_words
from drivers.parser import SkipCounter

SYNC = b"\xb5\x62"
HEADER_LEN = 6                      # sync, class, id, length
MAX_PAYLOAD = 8192                  # RAWX with 255 measurements is 8176 bytes

CLS_NAV, CLS_RXM, CLS_ACK, CLS_CFG, CLS_MON, CLS_AID = 0x01, 0x02, 0x05, 0x06, 0x0A, 0x0B
ID_NAV_PVT, ID_RXM_RAWX, ID_RXM_SFRBX, ID_AID_EPH = 0x07, 0x15, 0x13, 0x31
ID_ACK_NAK, ID_ACK_ACK = 0x00, 0x01
# Classes of the u-blox 6..9 protocols (NAV RXM INF ACK CFG UPD MON AID TIM ESF MGA LOG SEC HNR NAV2).
UBX_CLASSES = frozenset((0x01, 0x02, 0x04, 0x05, 0x06, 0x09, 0x0A, 0x0B, 0x0D, 0x10, 0x13, 0x21,
                         0x27, 0x28, 0x29))

GNSS_GPS = 0
SIG_GPS_L1CA = 0
LOCKTIME_MAX_MS = 64500
CP_STD_INVALID = 15
_LOCK_TOLERANCE_MS = 10.0           # lock time vs measurement interval rounding allowance

_RAWX_HEAD = struct.Struct("<dHbBBB2s")
_RAWX_MEAS = struct.Struct("<ddfBBBBHBBBBBB")
_SFRBX_HEAD = struct.Struct("<BBBBBBBB")
_NAV_PVT = struct.Struct("<IHBBBBBBIiBBBBiiiiIIiiiiiIIHH4sihH")
_ACK = struct.Struct("<BB")
_AID_EPH_HEAD = struct.Struct("<II")
_AID_EPH_WORDS = struct.Struct("<24I")
AID_EPH_LENGTHS = (_AID_EPH_HEAD.size, _AID_EPH_HEAD.size + _AID_EPH_WORDS.size)     # 8, 104

NAV_PVT_LEN = _NAV_PVT.size         # 92


_CK_WEIGHTS = np.arange(HEADER_LEN + MAX_PAYLOAD, 0, -1, dtype=np.int64)


def checksum(body: bytes | bytearray | memoryview) -> bytes:
    """8-bit Fletcher checksum CK_A, CK_B over class, id, length and payload.

    CK_A = sum of the n bytes, CK_B = sum of the running CK_A = sum of (n - i) * byte_i (mod 256).
    """
    n = len(body)
    if n <= 64 or n > len(_CK_WEIGHTS):
        a = b = 0
        for x in body:
            a = (a + x) & 0xFF
            b = (b + a) & 0xFF
        return bytes((a, b))
    x = np.frombuffer(body, dtype=np.uint8)
    return bytes((int(x.sum()) & 0xFF, int(x @ _CK_WEIGHTS[-n:]) & 0xFF))


def encode_frame(cls: int, msg_id: int, payload: bytes) -> bytes:
    """A complete UBX frame around ``payload``."""
    if len(payload) > 0xFFFF:
        raise ValueError(f"UBX payload of {len(payload)} bytes")
    body = struct.pack("<BBH", cls, msg_id, len(payload)) + payload
    return SYNC + body + checksum(body)


# ---- raw records -------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class RawxMeas:
    """One RXM-RAWX measurement block, raw fields (device-formats.md 1.1)."""

    pr_m: float
    cp_cyc: float
    do_hz: float                    # float32 on the wire
    gnss_id: int
    sv_id: int
    sig_id: int
    freq_id: int
    locktime_ms: int
    cno_dbhz: int
    pr_std: int                     # 4-bit index: 0.01 * 2^n m
    cp_std: int                     # 4-bit index: 0.004 * n cycles, 15 invalid
    do_std: int                     # 4-bit index: 0.002 * 2^n Hz
    trk_stat: int                   # bit0 prValid, bit1 cpValid, bit2 halfCyc, bit3 subHalfCyc
    reserved: int = 0


@dataclass(frozen=True, slots=True)
class RawxRaw:
    rcv_tow_s: float
    week: int
    leap_s: int
    rec_stat: int                   # bit0 leapSec, bit1 clkReset
    version: int
    meas: tuple[RawxMeas, ...]
    reserved: bytes = b"\x00\x00"


@dataclass(frozen=True, slots=True)
class SfrbxRaw:
    gnss_id: int
    sv_id: int
    sig_id: int
    freq_id: int
    chn: int
    version: int
    words: tuple[int, ...]
    reserved: int = 0


@dataclass(frozen=True, slots=True)
class NavPvtRaw:
    """UBX-NAV-PVT, raw fields and units as on the wire."""

    itow_ms: int
    year: int
    month: int
    day: int
    hour: int
    minute: int
    second: int
    valid: int
    t_acc_ns: int
    nano_ns: int
    fix_type: int                   # 0 none, 1 DR, 2 2D, 3 3D, 4 GNSS+DR, 5 time only
    flags: int                      # bit0 gnssFixOK
    flags2: int
    num_sv: int
    lon_1e7deg: int
    lat_1e7deg: int
    height_mm: int                  # above the ellipsoid
    hmsl_mm: int
    h_acc_mm: int
    v_acc_mm: int
    vel_n_mmps: int
    vel_e_mmps: int
    vel_d_mmps: int
    g_speed_mmps: int
    head_mot_1e5deg: int
    s_acc_mmps: int
    head_acc_1e5deg: int
    p_dop_001: int
    flags3: int                     # u-blox 9: bit0 invalidLlh; reserved on u-blox 8
    reserved: bytes
    head_veh_1e5deg: int
    mag_dec_001deg: int
    mag_acc_001deg: int


@dataclass(frozen=True, slots=True)
class AidEphRaw:
    """UBX-AID-EPH, raw fields (module docstring); ``words`` is () or the 24 data words."""

    svid: int
    how: int
    words: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class UbxAck:
    """UBX-ACK-ACK (``ack`` True) or ACK-NAK for the command of class ``cls``, id ``msg_id``."""

    cls: int
    msg_id: int
    ack: bool
    t_rx_ns: int = 0


# ---- payload decoders / encoders -----------------------------------------------------------

def decode_rawx(payload: bytes | memoryview) -> RawxRaw:
    n_total = len(payload)
    if n_total < _RAWX_HEAD.size:
        raise ValueError(f"RAWX payload of {n_total} bytes")
    tow, week, leap, num, rec, ver, res = _RAWX_HEAD.unpack_from(payload, 0)
    if n_total != _RAWX_HEAD.size + _RAWX_MEAS.size * num:
        raise ValueError(f"RAWX payload of {n_total} bytes for {num} measurements")
    meas = tuple(RawxMeas(*m) for m in _RAWX_MEAS.iter_unpack(payload[_RAWX_HEAD.size:]))
    return RawxRaw(tow, week, leap, rec, ver, meas, bytes(res))


def rawx_payload(r: RawxRaw) -> bytes:
    out = [_RAWX_HEAD.pack(r.rcv_tow_s, r.week, r.leap_s, len(r.meas), r.rec_stat, r.version, r.reserved)]
    for m in r.meas:
        out.append(_RAWX_MEAS.pack(m.pr_m, m.cp_cyc, m.do_hz, m.gnss_id, m.sv_id, m.sig_id, m.freq_id,
                                   m.locktime_ms, m.cno_dbhz, m.pr_std, m.cp_std, m.do_std,
                                   m.trk_stat, m.reserved))
    return b"".join(out)


def encode_rawx(r: RawxRaw) -> bytes:
    return encode_frame(CLS_RXM, ID_RXM_RAWX, rawx_payload(r))


def decode_sfrbx(payload: bytes | memoryview) -> SfrbxRaw:
    if len(payload) < _SFRBX_HEAD.size:
        raise ValueError(f"SFRBX payload of {len(payload)} bytes")
    gnss, sv, sig, freq, num, chn, ver, res = _SFRBX_HEAD.unpack_from(payload, 0)
    if len(payload) != _SFRBX_HEAD.size + 4 * num:
        raise ValueError(f"SFRBX payload of {len(payload)} bytes for {num} words")
    words = struct.unpack_from(f"<{num}I", payload, _SFRBX_HEAD.size)
    return SfrbxRaw(gnss, sv, sig, freq, chn, ver, words, res)


def encode_sfrbx(r: SfrbxRaw) -> bytes:
    payload = _SFRBX_HEAD.pack(r.gnss_id, r.sv_id, r.sig_id, r.freq_id, len(r.words), r.chn,
                               r.version, r.reserved) + struct.pack(f"<{len(r.words)}I", *r.words)
    return encode_frame(CLS_RXM, ID_RXM_SFRBX, payload)


def decode_nav_pvt(payload: bytes | memoryview) -> NavPvtRaw:
    if len(payload) != NAV_PVT_LEN:
        raise ValueError(f"NAV-PVT payload of {len(payload)} bytes, expected {NAV_PVT_LEN}")
    return NavPvtRaw(*_NAV_PVT.unpack(payload))


def encode_nav_pvt(r: NavPvtRaw) -> bytes:
    values = [getattr(r, name) for name in NavPvtRaw.__slots__]
    return encode_frame(CLS_NAV, ID_NAV_PVT, _NAV_PVT.pack(*values))


def encode_ack(cls: int, msg_id: int, ack: bool = True) -> bytes:
    return encode_frame(CLS_ACK, ID_ACK_ACK if ack else ID_ACK_NAK, _ACK.pack(cls, msg_id))


def decode_aid_eph(payload: bytes | memoryview) -> AidEphRaw:
    if len(payload) not in AID_EPH_LENGTHS:
        raise ValueError(f"AID-EPH payload of {len(payload)} bytes, expected 8 or 104")
    svid, how = _AID_EPH_HEAD.unpack_from(payload, 0)
    words = _AID_EPH_WORDS.unpack_from(payload, _AID_EPH_HEAD.size) if len(payload) > 8 else ()
    return AidEphRaw(svid, how, words)


def encode_aid_eph(r: AidEphRaw) -> bytes:
    if len(r.words) not in (0, 24):
        raise ValueError(f"AID-EPH with {len(r.words)} words, expected 0 or 24")
    payload = _AID_EPH_HEAD.pack(r.svid, r.how) + (_AID_EPH_WORDS.pack(*r.words) if r.words else b"")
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


def aid_eph_from_ephemeris(eph, tow_count: int = 0) -> AidEphRaw:
    """What a u-blox 8 answers for an SV whose ephemeris is ``eph`` (a GpsEphemeris)."""
    how, words = data_words(eph, tow_count)
    return AidEphRaw(eph.prn, how, tuple(w for sf in words for w in sf))


def ephemeris_from_aid_eph(r: AidEphRaw, ref_week: int | None = None, t_rx_ns: int = 0):
    """GpsEphemeris of an AID-EPH, None when it carries none; LnavError for bad content."""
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
    """The RAWX record a u-blox 9 would send for ``epoch`` (GPS L1 C/A signals only).

    Quantisation on the wire: Doppler float32, C/N0 1 dBHz, lock time 1 ms (saturating at
    64.5 s), standard deviations to their 4-bit grids. A slip is expressed the receiver's way,
    by the lock time: the caller restarts ``lock_time_s`` at a slip.
    """
    meas = []
    for s in epoch.sats:
        trk = ((1 if s.pr_valid else 0) | (2 if s.cp_valid else 0)
               | (4 if s.half_cycle_resolved else 0))
        lock = 0 if not math.isfinite(s.lock_time_s) else min(LOCKTIME_MAX_MS, int(round(s.lock_time_s * 1000.0)))
        cp_std = CP_STD_INVALID if not math.isfinite(s.cp_std_cyc) else max(0, min(14, int(round(s.cp_std_cyc / 0.004))))
        meas.append(RawxMeas(
            pr_m=s.pseudorange_m if s.pr_valid and math.isfinite(s.pseudorange_m) else 0.0,
            cp_cyc=s.carrier_phase_cyc if s.cp_valid and math.isfinite(s.carrier_phase_cyc) else 0.0,
            do_hz=s.doppler_hz if math.isfinite(s.doppler_hz) else 0.0,
            gnss_id=GNSS_GPS, sv_id=s.prn, sig_id=SIG_GPS_L1CA, freq_id=0, locktime_ms=lock,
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
    xyz = geodetic_to_ecef(math.radians(r.lat_1e7deg * 1e-7), math.radians(r.lon_1e7deg * 1e-7),
                           r.height_mm * 1e-3)
    return ReceiverPosition(receiver_id=receiver_id, tow_s=r.itow_ms * 1e-3,
                            ecef_m=(float(xyz[0]), float(xyz[1]), float(xyz[2])), t_rx_ns=t_rx_ns)


def _length_possible(cls: int, mid: int, length: int) -> bool:
    """Whether a payload length fits the layout of a message this parser decodes (checked
    before waiting for the payload, so a corrupted length does not hold the stream back)."""
    if cls == CLS_RXM and mid == ID_RXM_RAWX:
        return length >= _RAWX_HEAD.size and (length - _RAWX_HEAD.size) % _RAWX_MEAS.size == 0
    if cls == CLS_RXM and mid == ID_RXM_SFRBX:
        return _SFRBX_HEAD.size <= length <= _SFRBX_HEAD.size + 4 * 255 and length % 4 == 0
    if cls == CLS_NAV and mid == ID_NAV_PVT:
        return length == NAV_PVT_LEN
    if cls == CLS_ACK:
        return length == _ACK.size
    if cls == CLS_AID and mid == ID_AID_EPH:
        return length in (0, 1) + AID_EPH_LENGTHS          # 0, 1: polls (host -> receiver)
    return True


class _LockTracker:
    """Per-PRN carrier lock state for deriving ``slip`` from the RAWX lock time (module docstring)."""

    def __init__(self):
        self._last: dict[int, tuple[float, int, int]] = {}    # prn -> (t_s, locktime_ms, subHalfCyc)

    def slip(self, prn: int, t_s: float, locktime_ms: int, half_bits: int) -> bool:
        prev = self._last.get(prn)
        self._last[prn] = (t_s, locktime_ms, half_bits)
        if prev is None:
            return False
        dt_ms = (t_s - prev[0]) * 1000.0
        if locktime_ms + _LOCK_TOLERANCE_MS < dt_ms:
            return True
        return half_bits != prev[2]


class UbxParser(SkipCounter):
    """Incremental UBX parser producing typed frames (see the module docstring)."""

    def __init__(self, receiver_id: str = "a", week_hint: int | None = None):
        self.receiver_id = receiver_id
        self._buf = bytearray()
        self._skipping = False
        # full GPS week for LNAV subframes until a RAWX gives it (a log with SFRBX only)
        self._week: int | None = week_hint
        self._locks = _LockTracker()
        self.lnav = LnavAssembler()
        self.replies = None                       # a drivers.gnss.ReplyQueue while configuring
        self.config_status: dict = {}
        self.counters: dict[str, int] = {
            "bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0, "skipped_bytes": 0,
            "bad_class": 0, "bad_length": 0, "nmea": 0, "rawx": 0, "sfrbx": 0, "nav_pvt": 0, "acks": 0,
            "naks": 0, "other_messages": 0, "epochs": 0, "gps_l1_obs": 0, "other_signals": 0,
            "slips": 0, "sfrbx_gps_l1": 0, "sfrbx_other": 0, "positions": 0, "pvt_no_fix": 0,
            "aid_eph": 0, "aid_eph_empty": 0, "aid_eph_bad": 0,
        }
        self.counters.update(self.lnav.counters)
        self.counters.update(dict.fromkeys(CONFIG_COUNTERS, 0))

    @property
    def week(self) -> int | None:
        """The latest full GPS week seen in a RAWX (resolves the 10-bit LNAV week)."""
        return self._week

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list:
        c = self.counters
        c["bytes"] += len(data)
        buf = self._buf
        buf += data
        out: list = []
        pos = 0                                   # consumed prefix, deleted once at the end
        n = len(buf)
        while True:
            i = buf.find(SYNC, pos)
            j = buf.find(b"$", pos, i if i >= 0 else n)
            if j >= 0:                            # a text sentence before the next sync?
                self._count_skip(j - pos)
                pos = j
                state, stop = nmea_scan.match(buf, j, n)
                if state == nmea_scan.NEED_MORE:
                    break
                if state == nmea_scan.OK:
                    c["nmea"] += 1
                    self._skipping = False
                    pos = stop
                else:
                    self._count_skip(1)
                    pos += 1
                continue
            if i < 0:
                keep = 1 if n > pos and buf[n - 1] == SYNC[0] else 0
                self._count_skip(n - keep - pos)
                pos = n - keep
                break
            self._count_skip(i - pos)
            pos = i
            if n - pos < HEADER_LEN:
                break
            cls, mid, length = buf[pos + 2], buf[pos + 3], buf[pos + 4] | (buf[pos + 5] << 8)
            if cls not in UBX_CLASSES:
                c["bad_class"] += 1
                self._count_skip(1)
                pos += 1
                continue
            if length > MAX_PAYLOAD or not _length_possible(cls, mid, length):
                c["bad_length"] += 1
                self._count_skip(1)
                pos += 1
                continue
            end = pos + HEADER_LEN + length
            if n < end + 2:
                break
            body = memoryview(buf)[pos + 2:end]
            ok = checksum(body) == buf[end:end + 2]
            if not ok:
                body.release()
                c["crc_errors"] += 1
                self._count_skip(1)
                pos += 1
                continue
            payload = bytes(body[4:])
            body.release()
            if self._dispatch(cls, mid, payload, t_rx_ns, out):
                c["frames"] += 1
                self._skipping = False
                pos = end + 2
            else:                                # known message, impossible length: not a frame
                c["bad_length"] += 1
                self._count_skip(1)
                pos += 1
        if pos:
            del buf[:pos]
        return out

    def _dispatch(self, cls: int, mid: int, payload: bytes, t_rx_ns: int, out: list) -> bool:
        c = self.counters
        try:
            if cls == CLS_RXM and mid == ID_RXM_RAWX:
                epoch = self._epoch(payload, t_rx_ns)
                if epoch is None:
                    return False
                c["rawx"] += 1
                out.append(epoch)
            elif cls == CLS_RXM and mid == ID_RXM_SFRBX:
                raw = decode_sfrbx(payload)
                c["sfrbx"] += 1
                self._subframe(raw, t_rx_ns, out)
            elif cls == CLS_NAV and mid == ID_NAV_PVT:
                raw = decode_nav_pvt(payload)
                c["nav_pvt"] += 1
                if raw.flags & 1 and raw.fix_type in (2, 3, 4) and not raw.flags3 & 1:
                    out.append(position_from_nav_pvt(raw, self.receiver_id, t_rx_ns))
                    c["positions"] += 1
                else:
                    c["pvt_no_fix"] += 1
            elif cls == CLS_ACK and mid in (ID_ACK_ACK, ID_ACK_NAK):
                if len(payload) != _ACK.size:
                    return False
                a_cls, a_id = _ACK.unpack(payload)
                ack = mid == ID_ACK_ACK
                c["acks" if ack else "naks"] += 1
                frame = UbxAck(a_cls, a_id, ack, t_rx_ns)
                replies = self.replies            # read once: the configuration thread resets it
                if replies is not None:
                    replies.put(frame)
                else:
                    out.append(frame)
            elif cls == CLS_AID and mid == ID_AID_EPH and len(payload) in AID_EPH_LENGTHS:
                self._aid_eph(decode_aid_eph(payload), t_rx_ns, out)
            else:
                c["other_messages"] += 1
        except ValueError:
            return False
        return True

    def _epoch(self, payload: bytes, t_rx_ns: int) -> GnssEpoch | None:
        """RAWX payload -> epoch of the GPS L1 C/A signals (None: count field and length disagree).

        Works on the unpacked tuples (the fields of :class:`RawxMeas`) and builds objects only
        for GPS L1 C/A: a multi-GNSS receiver sends ten times more of the others.
        """
        c = self.counters
        tow, week, _, num, rec_stat, _, _ = _RAWX_HEAD.unpack_from(payload, 0)
        if len(payload) != _RAWX_HEAD.size + _RAWX_MEAS.size * num:
            return None
        self._week = week
        t_abs = week * SECONDS_PER_WEEK + tow
        sats = []
        for pr, cp, do, gnss, sv, sig, _, lock_ms, cno, pr_std, cp_std, do_std, trk, _ in \
                _RAWX_MEAS.iter_unpack(payload[_RAWX_HEAD.size:]):
            if gnss != GNSS_GPS or sig != SIG_GPS_L1CA or not 1 <= sv <= 32:
                continue
            pr_ok, cp_ok = bool(trk & 1), bool(trk & 2)
            slip = False
            if cp_ok:
                slip = self._locks.slip(sv, t_abs, lock_ms, trk & 0x08)
                c["slips"] += slip
            cp_std &= 0x0F
            sats.append(SatObservation(
                prn=sv, pseudorange_m=pr if pr_ok else math.nan, carrier_phase_cyc=cp if cp_ok else math.nan,
                doppler_hz=do, cn0_dbhz=float(cno), lock_time_s=lock_ms * 1e-3,
                pr_valid=pr_ok, cp_valid=cp_ok, half_cycle_resolved=bool(trk & 4), slip=slip,
                pr_std_m=0.01 * 2.0 ** (pr_std & 0x0F),
                cp_std_cyc=math.nan if cp_std == CP_STD_INVALID else 0.004 * cp_std,
                doppler_std_hz=0.002 * 2.0 ** (do_std & 0x0F)))
        c["gps_l1_obs"] += len(sats)
        c["other_signals"] += num - len(sats)
        c["epochs"] += 1
        return GnssEpoch(receiver_id=self.receiver_id, gps_week=week, tow_s=tow, t_rx_ns=t_rx_ns,
                         sats=tuple(sats), clock_reset=bool(rec_stat & 2))

    def _aid_eph(self, raw: AidEphRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        try:
            eph = ephemeris_from_aid_eph(raw, self._week, t_rx_ns)
        except LnavError:                         # a well-formed frame with unusable content
            c["aid_eph_bad"] += 1
            return
        if eph is None:
            c["aid_eph_empty"] += 1
            return
        c["aid_eph"] += 1
        out.append(eph)

    def _subframe(self, raw: SfrbxRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        if raw.gnss_id != GNSS_GPS or raw.sig_id != SIG_GPS_L1CA or not 1 <= raw.sv_id <= 32:
            c["sfrbx_other"] += 1
            return
        c["sfrbx_gps_l1"] += 1
        eph = self.lnav.push(raw.sv_id, raw.words, self._week, t_rx_ns)
        c.update(self.lnav.counters)
        if eph is not None:
            out.append(eph)


# ---- the daemon's driver hooks (drivers.gnss.replies, service.pipeline.GNSS_DRIVERS) ---------------

def parser(receiver_id: str) -> UbxParser:
    return UbxParser(receiver_id)


def configure(reader, **options) -> None:
    """On-open hook: configure the receiver (``drivers.gnss.ubx.config``) without blocking the reader.

    ``options`` go to :func:`drivers.gnss.ubx.config.run_configuration`: ``generation`` ("auto",
    "9", "8"), ``ports`` (u-blox 9 interfaces, default UART1 and USB), ``meas_period_ms``,
    ``timeout_s``, ``retries``; a bad value ends the run as ``failed`` with the reason in
    ``config_status``. Bind them with ``functools.partial(configure, ports=("UART2",))``.
    """
    from drivers.gnss.ubx.config import run_configuration
    start_configuration(reader, run_configuration, **options)
