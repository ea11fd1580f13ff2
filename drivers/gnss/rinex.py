"""RINEX 2.xx / 3.0x input: observation and navigation files -> core.frames typed frames.

Observations: one L1-band signal per satellite, the first of ``core.gnss.signals.PREFERRED_SIGNALS``
that the file has for it (RINEX 3 ``C L D S`` + band/attribute): GPS ``1C``; Galileo ``1C``, ``1X``,
``1B``; BeiDou ``2I`` (``1I`` in RINEX 3.02 files, read as ``2I``), then B1C ``1P``, ``1D``, ``1X``;
QZSS ``1C``; GLONASS ``1C`` with its frequency channel from ``GLONASS SLOT / FRQ #`` (kept out of
the DDs, counted). RINEX 2: GPS ``C1 L1 D1 S1`` only. Other systems (SBAS, NavIC) and signals
are skipped without parsing. A pair of observation files (master "a" and slave "b") plus a
navigation file then runs through the same pipeline as two live receivers.

* :func:`read_obs(path, receiver_id) -> RinexObs` -- header facts and a list of
  :class:`core.frames.GnssEpoch` (one per epoch record with flag 0 or 1).
* :func:`read_nav(path) -> RinexNav` -- :class:`core.frames.KeplerEphemeris` list (file order:
  GPS, Galileo I/NAV, BeiDou D1/D2, QZSS; GLONASS, SBAS and Galileo F/NAV records skipped and
  counted) and the broadcast Klobuchar coefficients if the header has them.

Observation mapping: LLI bit 0 (loss of lock since the previous epoch) -> ``slip``; LLI bit 1
(half-cycle ambiguity possible) -> ``half_cycle_resolved = False``; signal strength from the S
observable (dB-Hz). RINEX carries no lock time, so ``lock_time_s`` is NaN. Blank fields are NaN and
clear ``pr_valid`` / ``cp_valid``. ``t_rx_ns`` is set to the epoch's GPS time in ns since the GPS
epoch (a deterministic, monotonic stand-in for the host read time).

Robustness: a malformed header raises :class:`RinexError` naming the file and line. A malformed
epoch or satellite record is skipped and counted in ``RinexObs.rejected`` (the parser resyncs on
the next epoch marker); it never stops the file. Speed on the 3.4 MB Septentrio obs file: 0.04 s
here, 2.1 s with georinex restricted to GPS L1 C/A, 38 s with georinex for everything; the nav
file 1 ms vs 5 s (docs/gnss-core.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import datetime as _dt
import math
from pathlib import Path

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris, KlobucharIono, SatObservation
from core.gnss.orbit import EphemerisStore
from core.gnss.signals import PREFERRED_SIGNALS, canonical_signal
from core.gnss.timescales import BDT_TO_GPST_S, GPS_EPOCH, normalize

__all__ = ["RinexError", "RinexObs", "RinexNav", "read_obs", "read_nav", "gps_time_from_calendar",
           "ura_index_from_m"]

NAN = math.nan
_OBS_SYSTEMS = tuple(PREFERRED_SIGNALS)       # G E C J R
_NAV_SYSTEMS = ("G", "E", "C", "J")
_L1_TYPES_V2 = ("C1", "L1", "D1", "S1")
# URA index -> upper accuracy bound, m (IS-GPS-200 20.3.3.3.1.3); index 15 = no accuracy prediction.
_URA_M = (2.4, 3.4, 4.85, 6.85, 9.65, 13.65, 24.0, 48.0, 96.0, 192.0, 384.0, 768.0, 1536.0,
          3072.0, 6144.0)


class RinexError(ValueError):
    """A RINEX file that cannot be read; the message names file and line."""


@dataclass
class RinexObs:
    """Contents of one observation file (GPS L1 C/A part)."""

    version: float
    marker: str
    approx_ecef_m: tuple[float, float, float] | None
    interval_s: float | None
    epochs: list[GnssEpoch] = field(default_factory=list)
    signals: dict[str, tuple[str, ...]] = field(default_factory=dict)   # system -> signals read, preference order
    glonass_k: dict[int, int] = field(default_factory=dict)             # slot -> frequency channel
    rejected: dict[str, int] = field(default_factory=lambda: {"epoch": 0, "sat": 0, "event": 0})


@dataclass
class RinexNav:
    ephemerides: list[KeplerEphemeris] = field(default_factory=list)
    iono: KlobucharIono | None = None
    rejected: int = 0                                     # malformed records
    skipped: dict[str, int] = field(default_factory=dict)  # records not read: system -> count

    def ephemeris_store(self) -> EphemerisStore:
        """A new EphemerisStore with this file's ephemerides and Klobuchar coefficients."""
        store = EphemerisStore()
        for e in self.ephemerides:
            store.add(e)
        store.iono = self.iono
        return store


def gps_time_from_calendar(year: int, month: int, day: int, hour: int, minute: int,
                           second: float) -> tuple[int, float]:
    """Calendar date in the GPS time scale -> (full GPS week, seconds of week)."""
    d = _dt.datetime(year, month, day, hour, minute) - GPS_EPOCH
    total = d.days * 86400.0 + d.seconds + second
    week = int(total // SECONDS_PER_WEEK)
    return week, total - week * SECONDS_PER_WEEK


def ura_index_from_m(acc_m: float) -> int:
    """Smallest URA index whose bound covers the RINEX 'SV accuracy' in metres."""
    for i, bound in enumerate(_URA_M):
        if acc_m <= bound:
            return i
    return 15


def _year4(yy: int) -> int:
    return yy + (2000 if yy < 80 else 1900) if yy < 100 else yy


def _f(s: str) -> float:
    s = s.strip()
    return float(s.replace("D", "E").replace("d", "e")) if s else NAN


def _lines(path) -> list[str]:
    try:
        return Path(path).read_text(encoding="ascii", errors="replace").splitlines()
    except OSError as e:
        raise RinexError(f"{path}: cannot read ({e.strerror})") from None


def _read_versioned(path) -> tuple[list[str], float]:
    """The file's lines and the version from its RINEX VERSION / TYPE line (the first)."""
    lines = _lines(path)
    if not lines or "RINEX VERSION" not in lines[0][60:]:
        raise RinexError(f"{path}:1: not a RINEX file (no RINEX VERSION / TYPE)")
    try:
        return lines, float(lines[0][:9])
    except ValueError:
        raise RinexError(f"{path}:1: unreadable RINEX version {lines[0][:9]!r}") from None


# ---- observation files -------------------------------------------------------------------

def read_obs(path, receiver_id: str | None = None, systems: str | None = None) -> RinexObs:
    """Read a RINEX 2.xx or 3.0x observation file: one L1-band signal per satellite (module
    docstring); ``systems`` (RINEX letters, e.g. "GE") keeps only those systems' records."""
    lines, version = _read_versioned(path)
    if lines[0][20:21] not in ("O", "o"):
        raise RinexError(f"{path}:1: not an observation file (type {lines[0][20:21]!r})")
    marker, approx, interval = "", None, None
    types_v3: dict[str, list[str]] = {}
    types_v2: list[str] = []
    glo_k: dict[int, int] = {}
    i, ntypes_expected = 1, 0
    cur_sys = None
    while True:
        if i >= len(lines):
            raise RinexError(f"{path}: no END OF HEADER")
        ln = lines[i]
        label = ln[60:].strip()
        try:
            if label == "END OF HEADER":
                i += 1
                break
            if label == "MARKER NAME":
                marker = ln[:60].strip()
            elif label == "APPROX POSITION XYZ":
                approx = (float(ln[0:14]), float(ln[14:28]), float(ln[28:42]))
            elif label == "INTERVAL":
                interval = float(ln[:10])
            elif label == "SYS / # / OBS TYPES":
                if ln[0] != " ":
                    cur_sys = ln[0]
                    ntypes_expected = int(ln[3:6])
                    types_v3[cur_sys] = []
                if cur_sys is not None:
                    types_v3[cur_sys] += ln[7:60].split()
            elif label == "GLONASS SLOT / FRQ #":
                body = ln[4:60]
                for k in range(0, len(body.rstrip()), 7):
                    item = body[k:k + 7].split()
                    if len(item) == 2 and item[0][:1] == "R":
                        glo_k[int(item[0][1:])] = int(item[1])
            elif label == "# / TYPES OF OBSERV":
                if ln[:6].strip():
                    ntypes_expected = int(ln[:6])
                types_v2 += ln[6:60].split()
        except ValueError:
            raise RinexError(f"{path}:{i + 1}: malformed header line {label!r}") from None
        i += 1
    rx_id = receiver_id if receiver_id is not None else (marker or Path(path).stem)
    out = RinexObs(version, marker, approx, interval, glonass_k=glo_k)
    if version >= 3.0:
        columns = {k: v for k, v in _signal_columns(types_v3).items() if systems is None or k in systems}
        if not columns:
            raise RinexError(f"{path}: no L1-band observation types of GPS, Galileo, BeiDou, QZSS or GLONASS "
                             f"in the header")
        out.signals = {sys_: tuple(sig for sig, _ in cols) for sys_, cols in columns.items()}
        _read_body_v3(lines, i, columns, rx_id, out)
    else:
        if not types_v2 or len(types_v2) != ntypes_expected:
            raise RinexError(f"{path}: header lists {len(types_v2)} of {ntypes_expected} observation types")
        _read_body_v2(lines, i, types_v2, rx_id, out)
    return out


def _obs_field(rec: str, k: int) -> tuple[float, int, str]:
    """Value, LLI (0 if blank) and SSI character of the k-th 16-column field of ``rec``."""
    f = rec[16 * k:16 * k + 16]
    val = f[:14].strip()
    lli = f[14:15].strip()
    return (float(val) if val else NAN), (int(lli) if lli else 0), f[15:16]


def _make_sat(prn: int, pr: float, cp: float, dop: float, snr: float, lli: int, system: str = "G",
              signal: str = "1C", glonass_k: int | None = None) -> SatObservation:
    return SatObservation(
        prn=prn, pseudorange_m=pr, carrier_phase_cyc=cp, doppler_hz=dop, cn0_dbhz=snr,
        pr_valid=math.isfinite(pr) and pr > 0.0, cp_valid=math.isfinite(cp) and cp != 0.0,
        half_cycle_resolved=not (lli & 2), slip=bool(lli & 1), system=system, signal=signal,
        glonass_k=glonass_k)


def _l1_columns(types: list[str], wanted: tuple[str, ...]) -> list[int | None]:
    return [types.index(t) if t in types else None for t in wanted]


def _signal_columns(types_v3: dict[str, list[str]]) -> dict[str, list[tuple[str, list[int | None]]]]:
    """Per system, the preferred signals the header has (code and phase), each with the
    columns of its C, L, D, S types; the header's own spelling (BeiDou 1I) read as the core's."""
    out = {}
    for system, types in types_v3.items():
        if system not in _OBS_SYSTEMS:
            continue
        have = {}
        for t in types:
            if len(t) == 3 and t[0] in "CLDS":
                have.setdefault(canonical_signal(system, t[1:]), {})[t[0]] = types.index(t)
        cols = [(sig, [have[sig].get(k) for k in "CLDS"]) for sig in PREFERRED_SIGNALS[system]
                if sig in have and "C" in have[sig] and "L" in have[sig]]
        if cols:
            out[system] = cols
    return out


def _epoch_from(week: int, tow: float, rx_id: str, sats: list[SatObservation], clock_reset=False) -> GnssEpoch:
    t_ns = int(round((week * SECONDS_PER_WEEK + tow) * 1e9))
    sats.sort(key=lambda s: (s.system != "G", s.sv))        # GPS first (as before), then by name
    return GnssEpoch(receiver_id=rx_id, gps_week=week, tow_s=tow, t_rx_ns=t_ns, sats=tuple(sats),
                     clock_reset=clock_reset)


def _sat_from_fields(prn: int, rec: str, cols: list[int | None], system: str = "G", signal: str = "1C",
                     glonass_k: int | None = None) -> SatObservation | None:
    vals, lli_cp = [], 0
    for j, c in enumerate(cols):
        if c is None:
            vals.append(NAN)
            continue
        v, lli, _ = _obs_field(rec, c)
        vals.append(v)
        if j == 1:
            lli_cp = lli
    if all(math.isnan(v) for v in vals):
        return None
    return _make_sat(prn, vals[0], vals[1], vals[2], vals[3], lli_cp, system, signal, glonass_k)


def _read_body_v3(lines: list[str], i: int, columns: dict, rx_id: str, out: RinexObs) -> None:
    n = len(lines)
    while i < n:
        ln = lines[i]
        if not ln.startswith(">"):
            out.rejected["epoch"] += 1          # stray line: resync on the next '>'
            i += 1
            while i < n and not lines[i].startswith(">"):
                i += 1
            continue
        try:
            flag = int(ln[31:32] or "0")
            nsat = int(ln[32:35])
            week, tow = gps_time_from_calendar(int(ln[2:6]), int(ln[7:9]), int(ln[10:12]),
                                               int(ln[13:15]), int(ln[16:18]), float(ln[18:29]))
        except ValueError:
            out.rejected["epoch"] += 1
            i += 1
            continue
        i += 1
        if flag > 1:                             # event records: nsat header/comment lines follow
            out.rejected["event"] += 1 if flag != 6 else 0
            i += nsat
            continue
        sats = []
        end = min(i + nsat, n)
        while i < end:
            rec = lines[i]
            if rec.startswith(">"):              # truncated epoch: the next one starts here
                out.rejected["epoch"] += 1
                break
            i += 1
            system = rec[:1]
            cols = columns.get(system)
            if cols is None:
                continue
            try:
                prn = int(rec[1:3])
                k = out.glonass_k.get(prn) if system == "R" else None
                if system == "R" and k is None:
                    continue                     # a GLONASS slot without frequency channel
                sat = None
                for signal, c in cols:           # the first preferred signal with a phase or code
                    sat = _sat_from_fields(prn, rec[3:], c, system, signal, k)
                    if sat is not None and (sat.cp_valid or sat.pr_valid):
                        break
            except ValueError:
                out.rejected["sat"] += 1
                continue
            if sat is not None:
                sats.append(sat)
        out.epochs.append(_epoch_from(week, tow, rx_id, sats, clock_reset=(flag == 1)))


def _read_body_v2(lines: list[str], i: int, types: list[str], rx_id: str, out: RinexObs) -> None:
    cols = _l1_columns(types, _L1_TYPES_V2)
    ntypes = len(types)
    nlines_per_sat = (ntypes + 4) // 5
    n = len(lines)
    while i < n:
        ln = lines[i]
        try:
            flag = int(ln[28:29] or "0")
            nsat = int(ln[29:32])
            if flag <= 1:
                week, tow = gps_time_from_calendar(_year4(int(ln[1:3])), int(ln[4:6]), int(ln[7:9]),
                                                   int(ln[10:12]), int(ln[13:15]), float(ln[15:26]))
        except (ValueError, IndexError):
            out.rejected["epoch"] += 1
            i += 1
            continue
        i += 1
        if flag > 1:
            out.rejected["event"] += 1 if flag != 6 else 0
            i += nsat
            continue
        sv_ids = []
        text = ln[32:68]
        while len(sv_ids) < nsat:
            chunk = [text[k:k + 3] for k in range(0, len(text.rstrip()), 3)]
            sv_ids += chunk
            if len(sv_ids) < nsat:
                if i >= n:
                    break
                text = lines[i][32:68]
                i += 1
        sats = []
        for sv in sv_ids[:nsat]:
            rec = "".join(lines[j].ljust(80)[:80] for j in range(i, min(i + nlines_per_sat, n)))
            i += nlines_per_sat
            system = sv[0] if sv[0] != " " else "G"
            if system != "G":
                continue
            try:
                sat = _sat_from_fields(int(sv[1:3]), rec, cols)
            except ValueError:
                out.rejected["sat"] += 1
                continue
            if sat is not None:
                sats.append(sat)
        out.epochs.append(_epoch_from(week, tow, rx_id, sats, clock_reset=(flag == 1)))


# ---- navigation files --------------------------------------------------------------------

def read_nav(path) -> RinexNav:
    """Read GPS LNAV ephemerides and Klobuchar coefficients from a RINEX 2 or 3 nav file."""
    lines, version = _read_versioned(path)
    ftype = lines[0][20:21].upper()
    if ftype != "N":
        raise RinexError(f"{path}:1: not a GPS/mixed navigation file (type {ftype!r})")
    if version >= 3.0 and lines[0][40:41] not in _NAV_SYSTEMS + ("M", " "):
        raise RinexError(f"{path}:1: navigation file for system {lines[0][40:41]!r}, not "
                         f"GPS, Galileo, BeiDou, QZSS or mixed")
    alpha = beta = None
    i = 1
    while True:
        if i >= len(lines):
            raise RinexError(f"{path}: no END OF HEADER")
        ln = lines[i]
        label = ln[60:].strip()
        i += 1
        try:
            if label == "END OF HEADER":
                break
            if label == "IONOSPHERIC CORR" and ln[:4] == "GPSA":
                alpha = tuple(_f(ln[5 + 12 * k:17 + 12 * k]) for k in range(4))
            elif label == "IONOSPHERIC CORR" and ln[:4] == "GPSB":
                beta = tuple(_f(ln[5 + 12 * k:17 + 12 * k]) for k in range(4))
            elif label == "ION ALPHA":
                alpha = tuple(_f(ln[2 + 12 * k:14 + 12 * k]) for k in range(4))
            elif label == "ION BETA":
                beta = tuple(_f(ln[2 + 12 * k:14 + 12 * k]) for k in range(4))
        except ValueError:
            raise RinexError(f"{path}:{i}: malformed {label!r}") from None
    out = RinexNav()
    if alpha and beta and all(math.isfinite(v) for v in alpha + beta):
        out.iono = KlobucharIono(alpha=alpha, beta=beta)
    v3 = version >= 3.0
    indent = 4 if v3 else 3
    n = len(lines)
    while i < n:
        ln = lines[i]
        i += 1
        if not ln[:indent].strip():             # continuation line without a record start
            if ln.strip():
                out.rejected += 1
            continue
        # A record is its first line plus the continuation lines (indented) that follow it.
        block = [ln]
        while i < n and lines[i][:indent].strip() == "" and lines[i].strip():
            block.append(lines[i])
            i += 1
        system = ln[0] if v3 else "G"
        if system not in _NAV_SYSTEMS:
            out.skipped[system] = out.skipped.get(system, 0) + 1
            continue
        try:
            eph = _nav_record(block, v3, system)
        except (ValueError, IndexError):
            out.rejected += 1
            continue
        if eph is None:                          # a Galileo F/NAV record: E5a clock, not for E1
            out.skipped["E F/NAV"] = out.skipped.get("E F/NAV", 0) + 1
            continue
        out.ephemerides.append(eph)
    return out


def _nav_record(block: list[str], v3: bool, system: str = "G") -> KeplerEphemeris | None:
    """One record (8 lines) in RINEX 3.04 Tables A6 (GPS), A8 (Galileo), A10 (QZSS), A12
    (BeiDou) / RINEX 2.11 Table A4 field order; None for a Galileo F/NAV record.

    The four tables share the orbit fields' positions; they differ in the issue of data (GPS/QZSS
    IODE, IODC; Galileo IODnav; BeiDou AODE, AODC), the group delays (TGD; BGD E5a/E1, E5b/E1;
    TGD1, TGD2), the fit interval (GPS hours, QZSS flag) and the time scale of toc/toe/week
    (BeiDou: BDT, converted here to GPS time, +14 s and +1356 weeks; Galileo: GST seconds are GPS
    seconds and RINEX gives the week as the GPS week)."""
    if len(block) not in (8, 9):            # 9: some writers add a spare line
        raise ValueError("record of %d lines" % len(block))
    if v3:
        prn = int(block[0][1:3])
        t = (int(block[0][4:8]), int(block[0][9:11]), int(block[0][12:14]),
             int(block[0][15:17]), int(block[0][18:20]), float(block[0][21:23]))
        head = [block[0][23 + 19 * k:42 + 19 * k] for k in range(3)]
        off = 4
    else:
        prn = int(block[0][0:2])
        t = (_year4(int(block[0][3:5])), int(block[0][6:8]), int(block[0][9:11]),
             int(block[0][12:14]), int(block[0][15:17]), float(block[0][17:22]))
        head = [block[0][22 + 19 * k:41 + 19 * k] for k in range(3)]
        off = 3
    v = [_f(s) for s in head]
    for ln in block[1:8]:
        v += [_f(ln[off + 19 * k:off + 19 * k + 19]) for k in range(4)]
    (af0, af1, af2,
     iode, crs, dn, m0,
     cuc, e, cus, sqrta,
     toe, cic, om0, cis,
     i0, crc, omega, omdot,
     idot, field_5b, _week, _l2p,
     acc, health, field_6c, field_6d,
     _ttm, field_7b, *_rest) = v + [NAN] * max(0, 30 - len(v))
    required = (af0, af1, af2, crs, dn, m0, cuc, e, cus, sqrta, toe, cic, om0, cis, i0, crc,
                omega, omdot, idot, field_6c)
    if not all(math.isfinite(x) for x in required):
        raise ValueError("missing ephemeris field")
    tgd, tgd2, iodc = field_6c, 0.0, field_6d
    fit_flag = 0
    if system == "E":
        sources = int(field_5b) if math.isfinite(field_5b) else 0
        if not sources & 0b101:                  # neither I/NAV E1-B nor I/NAV E5b-I
            return None
        if not math.isfinite(field_6d):
            raise ValueError("missing BGD(E5b,E1)")
        tgd, tgd2, iodc = field_6d, field_6c, iode          # BGD(E1,E5b) for the I/NAV clock
    elif system == "C":
        if not math.isfinite(field_6d):
            raise ValueError("missing TGD2")
        tgd, tgd2, iodc = field_6c, field_6d, field_7b      # TGD1 (B1I), TGD2; AODC
    # Fit interval: GPS RINEX 3 gives hours (0 = unknown -> 4 h), some writers the flag itself;
    # QZSS gives the flag (0: 2 h), some writers hours.
    elif system == "J":
        fit_flag = 0 if (not math.isfinite(field_7b) or field_7b in (0.0, 2.0)) else 1
    else:
        fit_flag = 0 if (not math.isfinite(field_7b) or field_7b in (0.0, 4.0)) else 1
    # The week field goes with toe (RINEX 3.04 Table A6), but writers also give it modulo 1024
    # or as the week of transmission, which differs from toe's when toe lies just past a week
    # boundary. toe is within hours of toc, so the week of toe is the one that puts toe nearest
    # to the toc calendar date (RTKLIB does the same, ``adjweek``).
    toc_week, toc_tow = gps_time_from_calendar(*t)
    if system == "C":                        # the calendar is BDT (BDT week 0 = GPS week 1356)
        toc_week, toc_tow = normalize(toc_week, toc_tow + BDT_TO_GPST_S)
        toe = toe + BDT_TO_GPST_S
        if toe >= SECONDS_PER_WEEK:
            toe -= SECONDS_PER_WEEK
    week = toc_week + round((toc_tow - toe) / SECONDS_PER_WEEK)
    toc_s = (toc_week - week) * SECONDS_PER_WEEK + toc_tow    # relative to the week of toe
    return KeplerEphemeris(
        prn=prn, week=week, toe_s=toe, toc_s=toc_s,
        iode=int(iode) if math.isfinite(iode) else -1, iodc=int(iodc) if math.isfinite(iodc) else -1,
        sqrt_a_sqrtm=sqrta, e=e, i0_rad=i0, omega0_rad=om0, omega_rad=omega, m0_rad=m0,
        delta_n_rps=dn, idot_rps=idot, omega_dot_rps=omdot, cuc_rad=cuc, cus_rad=cus,
        crc_m=crc, crs_m=crs, cic_rad=cic, cis_rad=cis, af0_s=af0, af1_sps=af1, af2_sps2=af2,
        tgd_s=tgd, ura_index=ura_index_from_m(acc) if math.isfinite(acc) else 15,
        health=int(health) if math.isfinite(health) else 0, fit_interval_flag=fit_flag,
        system=system, tgd2_s=tgd2)
