"""Ashtech / Magellan (AC12, G12/DG14 family) binary raw data: layouts, records, checksums, encoders.

Facts: ../shared/reference/device-formats.md section 2. No AC12 manual was found; the layouts
are the G12/DG14 family's (Ashtech "type 3" MCA). Every binary field is big-endian::

    message = b"$PASHR," + 3-letter id + b"," + body + checksum + b"\\r\\n"
    MCA  50 bytes on the wire: 36-byte body + 1-byte XOR of the body
    PBN  69 bytes: 54-byte body + U2 = low 16 bits of the sum of the body's 27 BE shorts
    SNV 145 bytes: 130-byte body + U2 sum of its 65 BE shorts

Per satellite (MCA -> SatObservation, the parser's mapping; :func:`mca_records_from_epoch` is its
inverse): pseudorange = raw_range * c (unsmoothed code; the smoothing correction is not
applied), carrier phase = full_phase in cycles, Doppler = -doppler * 1e-4 Hz (Ashtech's Doppler
sign is opposite to RINEX per GNSSTk's MPC-to-RINEX conversion; UNVERIFIED for AC12 binary MCA,
so the parser counts ``doppler_sign_suspect`` whenever the phase rate between epochs disagrees
with that sign), C/N0 = ``ireg`` (dB-Hz on the G12/DG14; UNVERIFIED), ``cp_valid`` = not
warning bit 3 (mask 0x04, "carrier phase questionable"), ``pr_valid`` = not warning bit 4
(0x08), ``slip`` = warning bit 7 or 8 (0xC0, possible loss of lock / loss-of-lock counter
reset), ``half_cycle_resolved`` = polarity_known == 5. Records with goodbad == 0 (no
measurement) are left out. No lock time, no standard deviations (NaN).

SNV <-> KeplerEphemeris (angles in semicircles on the wire, times in s; prnnum is PRN - 1);
PBN <-> ReceiverPosition (ECEF, clock offset in m).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from functools import reduce
from operator import xor

from core.constants import C_MPS, PI_GPS, SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition
from drivers.gnss import nmea_scan
from drivers.gnss.lnav import resolve_week, toe_week, transmission_week

HEADER = b"$PASHR,"
HEADER_LEN = 11                      # "$PASHR,XXX,"
CRLF = b"\r\n"

_MCA = struct.Struct(">HBBBBBBBBBBddiI")
_PBN = struct.Struct(">i4sdddfffffH")
_SNV = struct.Struct(">hifiifffifdddiffffffdddffhhhBB")
_U2 = struct.Struct(">H")

MCA_LEN = HEADER_LEN + _MCA.size + 1 + 2          # 50
PBN_LEN = HEADER_LEN + _PBN.size + 2 + 2          # 69
SNV_LEN = HEADER_LEN + _SNV.size + 2 + 2          # 145
LENGTHS = {b"MCA": MCA_LEN, b"PBN": PBN_LEN, b"SNV": SNV_LEN}

SEQ_MS = 50                          # sequence tag unit
SEQ_PERIOD_MS = 1_800_000            # the tag wraps every 30 min
WEEK_MS = int(SECONDS_PER_WEEK * 1000)

WARN_CP_QUESTIONABLE = 0x04          # warning bit 3 (bits numbered from 1)
WARN_PR_QUESTIONABLE = 0x08          # bit 4
WARN_LOSS_OF_LOCK = 0x40             # bit 7, possible loss of lock
WARN_LOCK_RESET = 0x80               # bit 8, loss-of-lock counter reset
POLARITY_KNOWN = 5
GOODBAD_USED = 24


def xor8(body: bytes) -> int:
    return reduce(xor, body, 0)


def word_sum16(body: bytes) -> int:
    """Low 16 bits of the sum of ``body`` read as big-endian unsigned shorts (even length)."""
    return sum(struct.unpack(f">{len(body) // 2}H", body)) & 0xFFFF


# ---- raw records -------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class McaRecord:
    seq: int                 # 50 ms units modulo 30 min
    left: int                # records still to come this epoch
    prn: int
    el_deg: int
    az_2deg: int             # azimuth in 2-degree units
    chn: int
    warning: int
    goodbad: int
    polarity_known: int
    ireg: int
    qa_phase: int
    full_phase_cyc: float
    raw_range_s: float
    doppler_1e4hz: int
    smoothing: int


@dataclass(frozen=True, slots=True)
class PbnRaw:
    rcvtime_ms: int
    site: bytes
    x_m: float
    y_m: float
    z_m: float
    clock_m: float           # float32
    vx_mps: float
    vy_mps: float
    vz_mps: float
    clock_drift_mps: float
    pdop_100: int


@dataclass(frozen=True, slots=True)
class SnvRaw:
    wn: int
    tow_s: int
    tgd_s: float
    iodc: int
    toc_s: int
    af2: float
    af1: float
    af0: float
    iode: int
    delta_n_scps: float
    m0_sc: float
    e: float
    sqrt_a: float
    toe_s: int
    cic: float
    crc: float
    cis: float
    crs: float
    cuc: float
    cus: float
    omega0_sc: float
    omega_sc: float
    i0_sc: float
    omega_dot_scps: float
    idot_scps: float
    ura: int
    health: int
    fit: int
    prn_minus_1: int
    reserved: int = 0


@dataclass(frozen=True, slots=True)
class AshtechReply:
    """``$PASHR,ACK`` (ok) or ``$PASHR,NAK`` in answer to a ``$PASHS`` command."""

    ok: bool
    t_rx_ns: int = 0


# ---- encoders ------------------------------------------------------------------------------

def encode_mca(r: McaRecord) -> bytes:
    body = _MCA.pack(r.seq, r.left, r.prn, r.el_deg, r.az_2deg, r.chn, r.warning, r.goodbad,
                     r.polarity_known, r.ireg, r.qa_phase, r.full_phase_cyc, r.raw_range_s,
                     r.doppler_1e4hz, r.smoothing)
    return HEADER + b"MCA," + body + bytes((xor8(body),)) + CRLF


def encode_pbn(r: PbnRaw) -> bytes:
    body = _PBN.pack(r.rcvtime_ms, r.site, r.x_m, r.y_m, r.z_m, r.clock_m, r.vx_mps, r.vy_mps,
                     r.vz_mps, r.clock_drift_mps, r.pdop_100)
    return HEADER + b"PBN," + body + _U2.pack(word_sum16(body)) + CRLF


def encode_snv(r: SnvRaw) -> bytes:
    body = _SNV.pack(*(getattr(r, name) for name in SnvRaw.__slots__))
    return HEADER + b"SNV," + body + _U2.pack(word_sum16(body)) + CRLF


def reply_bytes(ok: bool = True) -> bytes:
    return b"$PASHR,ACK*3D\r\n" if ok else b"$PASHR,NAK*30\r\n"


def command(text: str) -> bytes:
    """A ``$PASHS`` command line with its ``*hh`` checksum and CR LF."""
    body = text.lstrip("$").encode("ascii")
    return b"$" + body + b"*%02X\r\n" % nmea_scan.checksum(body)


def decode(message: bytes) -> McaRecord | PbnRaw | SnvRaw:
    """The raw record of one complete binary message (header to CR LF); ValueError if it is
    not a well-formed MCA, PBN or SNV of the G12/DG14 layout."""
    mid = message[7:10]
    length = LENGTHS.get(mid)
    if not message.startswith(HEADER) or length is None or message[10:11] != b",":
        raise ValueError(f"not a $PASHR,MCA/PBN/SNV message: {message[:11]!r}")
    if len(message) != length or not message.endswith(CRLF):
        raise ValueError(f"{mid.decode()}: {len(message)} bytes, the layout has {length}")
    record = decode_body(mid, message[HEADER_LEN:-2])
    if record is None:
        raise ValueError(f"{mid.decode()}: checksum mismatch")
    return record


def decode_body(mid: bytes, body: bytes) -> McaRecord | PbnRaw | SnvRaw | None:
    """Body + checksum -> record, or None if the checksum does not match."""
    if mid == b"MCA":
        return McaRecord(*_MCA.unpack(body[:-1])) if xor8(body[:-1]) == body[-1] else None  # checksum-check
    if word_sum16(body[:-2]) != _U2.unpack(body[-2:])[0]:  # checksum-check
        return None
    return PbnRaw(*_PBN.unpack(body[:-2])) if mid == b"PBN" else SnvRaw(*_SNV.unpack(body[:-2]))


# ---- typed frames <-> raw records --------------------------------------------------------

def seq_tag(tow_s: float) -> int:
    """Sequence tag of a GPS time of week (50 ms units modulo 30 min)."""
    return (int(round(tow_s * 1000.0)) % SEQ_PERIOD_MS) // SEQ_MS


def mca_records_from_epoch(epoch: GnssEpoch, el_az_deg: dict[int, tuple[float, float]] | None = None) -> list[McaRecord]:
    """The MCA records an AC12 would send for ``epoch`` (inverse of the parser's mapping).

    The epoch time must lie on the 50 ms grid of the sequence tag. Quantisation: Doppler to
    1e-4 Hz, C/N0 to 1 dB-Hz; elevation/azimuth from ``el_az_deg``
    (default 45 deg / 0 deg). A slip sets the loss-of-lock-counter-reset warning bit.
    """
    out = []
    sats = epoch.sats
    for k, s in enumerate(sats):
        el, az = (el_az_deg or {}).get(s.prn, (45.0, 0.0))
        warning = ((0 if s.cp_valid else WARN_CP_QUESTIONABLE) | (0 if s.pr_valid else WARN_PR_QUESTIONABLE)
                   | (WARN_LOCK_RESET if s.slip else 0))
        out.append(McaRecord(
            seq=seq_tag(epoch.tow_s), left=len(sats) - 1 - k, prn=s.prn,
            el_deg=max(0, min(90, int(round(el)))), az_2deg=int(round(az / 2.0)) % 180, chn=k + 1,
            warning=warning, goodbad=GOODBAD_USED, polarity_known=POLARITY_KNOWN if s.half_cycle_resolved else 0,
            ireg=0 if not math.isfinite(s.cn0_dbhz) else max(0, min(255, int(round(s.cn0_dbhz)))),
            qa_phase=95,
            full_phase_cyc=s.carrier_phase_cyc if s.cp_valid and math.isfinite(s.carrier_phase_cyc) else 0.0,
            raw_range_s=s.pseudorange_m / C_MPS if s.pr_valid and math.isfinite(s.pseudorange_m) else 0.0,
            doppler_1e4hz=0 if not math.isfinite(s.doppler_hz) else int(round(-s.doppler_hz * 1e4)),
            smoothing=0))
    return out


def snv_from_ephemeris(eph: KeplerEphemeris, tow_s: float) -> SnvRaw:
    """The SNV record of ``eph`` as sent at GPS time of week ``tow_s`` (wn = that time's week)."""
    sc = PI_GPS
    return SnvRaw(
        wn=transmission_week(eph.week, eph.toe_s, tow_s), tow_s=int(tow_s), tgd_s=eph.tgd_s,
        iodc=eph.iodc, toc_s=int(eph.toc_s), af2=eph.af2_sps2, af1=eph.af1_sps, af0=eph.af0_s,
        iode=eph.iode, delta_n_scps=eph.delta_n_rps / sc, m0_sc=eph.m0_rad / sc, e=eph.e,
        sqrt_a=eph.sqrt_a_sqrtm, toe_s=int(eph.toe_s), cic=eph.cic_rad, crc=eph.crc_m,
        cis=eph.cis_rad, crs=eph.crs_m, cuc=eph.cuc_rad, cus=eph.cus_rad,
        omega0_sc=eph.omega0_rad / sc, omega_sc=eph.omega_rad / sc, i0_sc=eph.i0_rad / sc,
        omega_dot_scps=eph.omega_dot_rps / sc, idot_scps=eph.idot_rps / sc,
        ura=eph.ura_index, health=eph.health, fit=eph.fit_interval_flag, prn_minus_1=eph.prn - 1)


def ephemeris_from_snv(r: SnvRaw, week_hint: int | None = None, t_rx_ns: int = 0) -> KeplerEphemeris:
    """SI ephemeris from SNV; a week below 1024 is taken as a 10-bit week (resolved near
    ``week_hint``, else in the 2019-2038 era)."""
    wn = r.wn if r.wn >= 1024 else resolve_week(r.wn, week_hint)
    sc = PI_GPS
    return KeplerEphemeris(
        prn=r.prn_minus_1 + 1, week=toe_week(wn, r.toe_s, r.tow_s), toe_s=float(r.toe_s),
        toc_s=float(r.toc_s), iode=r.iode, iodc=r.iodc, sqrt_a_sqrtm=r.sqrt_a, e=r.e,
        i0_rad=r.i0_sc * sc, omega0_rad=r.omega0_sc * sc, omega_rad=r.omega_sc * sc,
        m0_rad=r.m0_sc * sc, delta_n_rps=r.delta_n_scps * sc, idot_rps=r.idot_scps * sc,
        omega_dot_rps=r.omega_dot_scps * sc, cuc_rad=r.cuc, cus_rad=r.cus, crc_m=r.crc,
        crs_m=r.crs, cic_rad=r.cic, cis_rad=r.cis, af0_s=r.af0, af1_sps=r.af1, af2_sps2=r.af2,
        tgd_s=r.tgd_s, ura_index=r.ura, health=r.health, fit_interval_flag=r.fit, t_rx_ns=t_rx_ns)


def pbn_from_position(pos: ReceiverPosition, site: bytes = b"CMPS", pdop_100: int = 150) -> PbnRaw:
    x, y, z = pos.ecef_m
    return PbnRaw(rcvtime_ms=int(round(pos.tow_s * 1000.0)), site=site, x_m=x, y_m=y, z_m=z,
                  clock_m=pos.clock_bias_m if math.isfinite(pos.clock_bias_m) else 0.0,
                  vx_mps=0.0, vy_mps=0.0, vz_mps=0.0, clock_drift_mps=0.0, pdop_100=pdop_100)

