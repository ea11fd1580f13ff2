"""Ashtech / Magellan (AC12, G12/DG14 family) binary raw data: $PASHR,MCA / PBN / SNV.

Facts: ../shared/reference/device-formats.md section 2. No AC12 manual was found; the layouts
are the G12/DG14 family's (Ashtech "type 3" MCA). Every binary field is big-endian::

    message = b"$PASHR," + 3-letter id + b"," + body + checksum + b"\\r\\n"
    MCA  50 bytes on the wire: 36-byte body + 1-byte XOR of the body
    PBN  69 bytes: 54-byte body + U2 = low 16 bits of the sum of the body's 27 BE shorts
    SNV 145 bytes: 130-byte body + U2 sum of its 65 BE shorts

Parser (:class:`AshtechParser`, the ``drivers.parser.FrameParser`` interface). The stream is
scanned for ``$``. A binary message of a known id is accepted when CR LF sits where the
layout puts it and the checksum matches. A message whose length disagrees with the layout (for
example the 52-byte MCA that GNSSTk's decoder expects) is not parsed: it is counted as
``layout_mismatch`` plus ``layout_<ID>_<n>`` with its measured length ``n`` (the distance to
the CR LF that precedes the next ``$``), or as ``ascii_format`` when the receiver sends the
ASCII form; a message cut short by the next one is counted as ``truncated``;
:attr:`AshtechParser.last_rejection` says it in words. Text sentences are
recognised (:mod:`drivers.gnss.nmea_scan`): ``$PASHR,ACK`` / ``$PASHR,NAK`` become
:class:`AshtechReply` frames (given to the reply queue of a running configuration,
:func:`run_configuration`, instead), other sentences are counted. After any
rejection the scan resumes one byte after the rejected ``$``, so no good message is lost.

Epochs. MCA carries one satellite per message, with a sequence tag (50 ms units modulo
30 min, GPS time) and ``left`` = records still to come in this epoch. An epoch is the run of
records with one sequence tag: it is issued at the record with ``left == 0``, or, if that one
was lost, when a record with another tag arrives (counted ``mca_epochs_incomplete``). MCA has
no week or time of week: the tag is placed on the absolute GPS time scale next to an anchor,
which is the last PBN time (rcvtime, ms of week) or the previous epoch; the week comes from
the last SNV or the constructor's ``week_hint``. Epochs that arrive before the first anchor (a
PBN and a week, in either order) are kept, up to :data:`MAX_UNTIMED_EPOCHS`, and issued as
soon as it exists; older ones are dropped (``mca_no_time``).

Per satellite (SatObservation): pseudorange = raw_range * c (unsmoothed code; the smoothing
correction is not applied), carrier phase = full_phase in cycles, Doppler = -doppler * 1e-4 Hz
(Ashtech's Doppler sign is opposite to RINEX per GNSSTk's MPC-to-RINEX conversion;
UNVERIFIED for AC12 binary MCA, so the parser counts ``doppler_sign_suspect`` whenever the
phase rate between epochs disagrees with that sign), C/N0 = ``ireg`` (dB-Hz on the G12/DG14;
UNVERIFIED), ``cp_valid`` = not warning bit 3 (mask 0x04, "carrier phase questionable"),
``pr_valid`` = not warning bit 4 (0x08), ``slip`` = warning bit 7 or 8 (0xC0, possible loss of
lock / loss-of-lock counter reset), ``half_cycle_resolved`` = polarity_known == 5. Records
with goodbad == 0 (no measurement) are left out. No lock time, no standard deviations (NaN).

SNV -> KeplerEphemeris (angles in semicircles on the wire, times in s; prnnum is PRN - 1);
PBN -> ReceiverPosition (ECEF, clock offset in m).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from functools import reduce
from operator import xor
from typing import Any, Callable

from core.constants import C_MPS, PI_GPS, SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import nmea_scan
from drivers.gnss.replies import CONFIG_COUNTERS, ReplyQueue, send_with_reply, start_configuration
from drivers.gnss.lnav import resolve_week, toe_week, transmission_week
from drivers.parser import SkipCounter

HEADER = b"$PASHR,"
HEADER_LEN = 11                      # "$PASHR,XXX,"
CRLF = b"\r\n"
MAX_SCAN = 512                       # how far a mis-sized message is followed to measure it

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
_MAX_LAYOUT_KEYS = 8
MAX_UNTIMED_EPOCHS = 4               # epochs kept while waiting for the first time anchor


def _nearest(value: int, period: int, ref: float) -> int:
    """``value`` plus the multiple of ``period`` that brings it nearest to ``ref``."""
    return value + period * round((ref - value) / period)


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
    record = _decode_body(mid, message[HEADER_LEN:-2])
    if record is None:
        raise ValueError(f"{mid.decode()}: checksum mismatch")
    return record


def _decode_body(mid: bytes, body: bytes) -> McaRecord | PbnRaw | SnvRaw | None:
    """Body + checksum -> record, or None if the checksum does not match."""
    if mid == b"MCA":
        return McaRecord(*_MCA.unpack(body[:-1])) if xor8(body[:-1]) == body[-1] else None
    if word_sum16(body[:-2]) != _U2.unpack(body[-2:])[0]:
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


# ---- parser ------------------------------------------------------------------------------

class AshtechParser(SkipCounter):
    """Incremental parser of $PASHR,MCA / PBN / SNV streams (see the module docstring)."""

    def __init__(self, receiver_id: str = "a", week_hint: int | None = None):
        self.receiver_id = receiver_id
        self._buf = bytearray()
        self._skipping = False
        self._week: int | None = week_hint
        self._anchor_ms: int | None = None          # absolute GPS time, ms since the GPS epoch
        self._pending: list[McaRecord] = []
        self._pending_t_rx_ns = 0
        self._pbn_tow_ms: int | None = None          # a PBN time seen before any week
        self._untimed: list[tuple[list[McaRecord], int]] = []
        self._last_phase: dict[int, tuple[int, float]] = {}   # prn -> (t_ms, phase cyc)
        self._issued: dict[int, tuple[int, int, int]] = {}
        self.last_rejection = ""
        self.replies = None                       # a drivers.gnss.replies.ReplyQueue while configuring
        self.config_status: dict = {}
        self.counters: dict[str, int] = {
            "bytes": 0, "frames": 0, "crc_errors": 0, "resyncs": 0, "skipped_bytes": 0,
            "layout_mismatch": 0, "ascii_format": 0, "truncated": 0, "unknown_message": 0, "nmea": 0,
            "mca": 0, "pbn": 0, "snv": 0, "acks": 0, "naks": 0, "epochs": 0,
            "mca_epochs_incomplete": 0, "mca_no_time": 0, "mca_no_measurement": 0,
            "doppler_sign_suspect": 0, "positions": 0, "pbn_no_fix": 0, "ephemerides": 0,
            "eph_repeats": 0, **dict.fromkeys(CONFIG_COUNTERS, 0),
        }

    # -- byte level --
    def _reject(self, counter: str, why: str) -> None:
        self.counters[counter] += 1
        self.last_rejection = why

    def feed(self, data: bytes, t_rx_ns: int = 0) -> list:
        c = self.counters
        c["bytes"] += len(data)
        buf = self._buf
        buf += data
        out: list = []
        pos, n = 0, len(buf)
        while True:
            j = buf.find(b"$", pos)
            if j < 0:
                self._count_skip(n - pos)
                pos = n
                break
            self._count_skip(j - pos)
            pos = j
            step = self._message(buf, j, n, t_rx_ns, out)
            if step == 0:                       # need more bytes
                break
            if step > 0:
                c["frames"] += 1
                self._skipping = False
                pos = j + step
            else:                               # rejected: resume after this '$'
                self._count_skip(1)
                pos = j + 1
        if pos:
            del buf[:pos]
        return out

    def _message(self, buf: bytearray, j: int, n: int, t_rx_ns: int, out: list) -> int:
        """Length of the good message at ``j``, 0 to wait for more bytes, -1 if rejected."""
        avail = n - j
        head = bytes(buf[j:j + HEADER_LEN])
        if not HEADER.startswith(head[:7]):
            return self._text(buf, j, n, t_rx_ns, out)
        if avail < HEADER_LEN:
            return 0
        mid = head[7:10]
        length = LENGTHS.get(mid)
        if length is None or head[10:11] != b",":
            return self._text(buf, j, n, t_rx_ns, out)
        name = mid.decode()
        # another message starting inside this one's span: this one was cut short, or it ends
        # (CR LF) early because its layout is shorter than the G12/DG14 one
        k = buf.find(HEADER, j + 1, min(n, j + length))
        if k >= 0:
            if buf[k - 2:k] == CRLF:
                return self._layout_mismatch(buf, j, k - j, name, length)
            self._reject("truncated", f"{name}: cut short after {k - j} bytes by the next message")
            return -1
        if avail < length:
            return 0
        if buf[j + length - 2:j + length] == CRLF:
            frame = bytes(buf[j:j + length])
            if self._binary(mid, frame[HEADER_LEN:-2], t_rx_ns, out):
                return length
            self._reject("crc_errors", f"{name}: checksum mismatch")
            return -1
        # CR LF is not where the layout puts it: measure the message up to the next "\r\n$".
        k = buf.find(b"\r\n$", j + HEADER_LEN, min(n, j + MAX_SCAN))
        if k < 0 and avail < MAX_SCAN:
            return 0
        return self._layout_mismatch(buf, j, k + 2 - j if k >= 0 else None, name, length)

    def _layout_mismatch(self, buf: bytearray, j: int, size: int | None, name: str, expected: int) -> int:
        """Report a message of ``size`` bytes (None: longer than MAX_SCAN) that the layout does not fit."""
        if size is not None and all(0x20 <= x < 0x7F for x in buf[j + HEADER_LEN:j + size - 2]):
            self._reject("ascii_format", f"{name}: ASCII form received ({size} bytes); enable the binary form")
            return -1
        self._reject("layout_mismatch",
                     f"{name}: {size if size is not None else f'> {MAX_SCAN}'} bytes on the wire, "
                     f"the G12/DG14 layout has {expected}; not parsed")
        key = f"layout_{name}_{size if size is not None else 'long'}"
        if key in self.counters or sum(k.startswith("layout_") for k in self.counters) <= _MAX_LAYOUT_KEYS:
            self.counters[key] = self.counters.get(key, 0) + 1
        return -1

    def _text(self, buf: bytearray, j: int, n: int, t_rx_ns: int, out: list) -> int:
        state, stop = nmea_scan.match(buf, j, n)
        if state == nmea_scan.NEED_MORE:
            return 0
        if state == nmea_scan.BAD:
            if buf.startswith(HEADER, j):
                self._reject("unknown_message", f"$PASHR,{bytes(buf[j + 7:j + 10])!r}: not a known message")
            return -1
        line = bytes(buf[j:stop])
        if line.startswith(b"$PASHR,ACK*") or line.startswith(b"$PASHR,NAK*"):
            ok = line[7:10] == b"ACK"
            self.counters["acks" if ok else "naks"] += 1
            replies = self.replies                # read once: the configuration thread resets it
            if replies is not None:
                replies.put(AshtechReply(ok, t_rx_ns))
            else:
                out.append(AshtechReply(ok, t_rx_ns))
        else:
            self.counters["nmea"] += 1
        return stop - j

    def _binary(self, mid: bytes, body: bytes, t_rx_ns: int, out: list) -> bool:
        record = _decode_body(mid, body)
        if record is None:
            return False
        if isinstance(record, McaRecord):
            self.counters["mca"] += 1
            self._mca(record, t_rx_ns, out)
        elif isinstance(record, PbnRaw):
            self.counters["pbn"] += 1
            self._pbn(record, t_rx_ns, out)
        else:
            self.counters["snv"] += 1
            self._snv(record, t_rx_ns, out)
        return True

    # -- message level --
    def _pbn(self, r: PbnRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        if r.x_m == 0.0 and r.y_m == 0.0 and r.z_m == 0.0 or not 0 <= r.rcvtime_ms < WEEK_MS:
            c["pbn_no_fix"] += 1
            return
        c["positions"] += 1
        out.append(ReceiverPosition(self.receiver_id, r.rcvtime_ms * 1e-3, (r.x_m, r.y_m, r.z_m),
                                    clock_bias_m=float(r.clock_m), t_rx_ns=t_rx_ns))
        if self._anchor_ms is not None:
            self._set_anchor(_nearest(r.rcvtime_ms, WEEK_MS, self._anchor_ms), out)
        elif self._week is not None:
            self._set_anchor(self._week * WEEK_MS + r.rcvtime_ms, out)
        else:
            self._pbn_tow_ms = r.rcvtime_ms              # anchored once a week is known

    def _snv(self, r: SnvRaw, t_rx_ns: int, out: list) -> None:
        c = self.counters
        eph = ephemeris_from_snv(r, self._week, t_rx_ns)
        key = (eph.iode, eph.iodc, r.toe_s)
        if self._issued.get(eph.prn) == key:
            c["eph_repeats"] += 1
        else:
            self._issued[eph.prn] = key
            c["ephemerides"] += 1
            out.append(eph)
        if self._week is None:
            wn = r.wn if r.wn >= 1024 else resolve_week(r.wn, None)
            self._week = wn
            if self._anchor_ms is None and self._pbn_tow_ms is not None:
                self._set_anchor(_nearest(self._pbn_tow_ms, WEEK_MS, wn * WEEK_MS + r.tow_s * 1000), out)

    def _set_anchor(self, t_ms: int, out: list) -> None:
        """A known absolute time: issue the epochs that were waiting for one."""
        self._anchor_ms = t_ms
        self._week = t_ms // WEEK_MS
        untimed, self._untimed = self._untimed, []
        for recs, t_rx_ns in untimed:
            self._issue(recs, t_rx_ns, out)

    def _mca(self, r: McaRecord, t_rx_ns: int, out: list) -> None:
        if self._pending and r.seq != self._pending[0].seq:
            self.counters["mca_epochs_incomplete"] += 1
            self._flush(out)
        self._pending.append(r)
        self._pending_t_rx_ns = t_rx_ns
        if r.left == 0:
            self._flush(out)

    def _flush(self, out: list) -> None:
        recs, self._pending = self._pending, []
        if self._anchor_ms is not None:
            self._issue(recs, self._pending_t_rx_ns, out)
            return
        self._untimed.append((recs, self._pending_t_rx_ns))
        if len(self._untimed) > MAX_UNTIMED_EPOCHS:
            del self._untimed[0]
            self.counters["mca_no_time"] += 1

    def _issue(self, recs: list[McaRecord], t_rx_ns: int, out: list) -> None:
        c = self.counters
        t_ms = _nearest(recs[0].seq * SEQ_MS, SEQ_PERIOD_MS, self._anchor_ms)
        self._anchor_ms = t_ms
        sats = []
        for r in recs:
            if r.goodbad == 0:
                c["mca_no_measurement"] += 1
                continue
            cp_ok = not r.warning & WARN_CP_QUESTIONABLE
            pr_ok = not r.warning & WARN_PR_QUESTIONABLE
            slip = bool(r.warning & (WARN_LOSS_OF_LOCK | WARN_LOCK_RESET))
            doppler_hz = -r.doppler_1e4hz * 1e-4
            if cp_ok:
                self._check_doppler_sign(r.prn, t_ms, r.full_phase_cyc, doppler_hz, slip)
            sats.append(SatObservation(
                prn=r.prn, pseudorange_m=r.raw_range_s * C_MPS if pr_ok else math.nan,
                carrier_phase_cyc=r.full_phase_cyc if cp_ok else math.nan, doppler_hz=doppler_hz,
                cn0_dbhz=float(r.ireg), pr_valid=pr_ok, cp_valid=cp_ok,
                half_cycle_resolved=r.polarity_known == POLARITY_KNOWN, slip=slip))
        c["epochs"] += 1
        week, tow_ms = divmod(t_ms, WEEK_MS)
        out.append(GnssEpoch(self.receiver_id, int(week), tow_ms * 1e-3, t_rx_ns, tuple(sats)))

    def _check_doppler_sign(self, prn: int, t_ms: int, phase: float, doppler_hz: float, slip: bool) -> None:
        prev = self._last_phase.get(prn)
        self._last_phase[prn] = (t_ms, phase)
        if prev is None or slip or abs(doppler_hz) < 100.0:
            return
        dt_s = (t_ms - prev[0]) * 1e-3
        if not 0.0 < dt_s <= 2.0:
            return
        rate = (phase - prev[1]) / dt_s                 # RINEX: d(phase)/dt = -doppler
        if abs(rate + doppler_hz) > abs(rate - doppler_hz):
            self.counters["doppler_sign_suspect"] += 1


# ---- configuration -------------------------------------------------------------------------

def enable_commands(port: str = "A", period_s: int = 1) -> list[bytes]:
    """$PASHS commands: recording interval, then MCA, PBN and SNV output on ``port``.

    ``$PASHS,RCI`` sets the output interval of the raw messages (Z-12/G12); ``$PASHS,RAW,<msg>,
    <port>,ON`` enables one message (G12/DG14 family; DG14 manual p.185).
    """
    return [command(f"PASHS,RCI,{period_s}")] + [command(f"PASHS,RAW,{m},{port},ON") for m in ("MCA", "PBN", "SNV")]


def _reply_verdict(reply: Any) -> bool | None:
    return reply.ok if isinstance(reply, AshtechReply) else None


def run_configuration(write: Callable[[bytes], Any], replies: ReplyQueue, *, port: str = "A",
              period_s: int = 1, timeout_s: float = 1.0, retries: int = 2,
              clock: Callable[[], float] = time.monotonic) -> dict:
    """Send :func:`enable_commands`, each waiting for ``$PASHR,ACK``; status dict as ``drivers.gnss.replies``."""
    steps: list[dict] = []
    for cmd in enable_commands(port, period_s):
        name = cmd.split(b"*")[0].decode()
        result, attempts = send_with_reply(write, replies, cmd, _reply_verdict,
                                           timeout_s=timeout_s, retries=retries, clock=clock)
        steps.append({"msg": name, "result": result, "attempts": attempts})
        if result != "ack":
            return {"state": "failed", "steps": steps, "error": f"{name}: {result}"}
    return {"state": "ok", "steps": steps, "error": ""}


# ---- the daemon's driver hooks (drivers.gnss.replies, service.pipeline.GNSS_DRIVERS) ---------------

def parser(receiver_id: str) -> AshtechParser:
    return AshtechParser(receiver_id)


def configure(reader, **options) -> None:
    """On-open hook: send the $PASHS commands (:func:`run_configuration`) without blocking the reader.

    ``options`` go to :func:`run_configuration`: ``port`` (the receiver's port letter the
    stream comes out of, default "A"), ``period_s``, ``timeout_s``, ``retries``. Bind them with
    ``functools.partial(configure, port="B")``.
    """
    start_configuration(reader, run_configuration, **options)
