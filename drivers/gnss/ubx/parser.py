"""The UBX parser: checksummed frames (``framing.UbxFramer``) -> typed frames of ``core.frames``.

Frames out:

* RXM-RAWX -> :class:`core.frames.GnssEpoch` with the L1-band signals of the systems the
  parser emits (``systems``, RINEX letters; default all of G E C J R): GPS L1 C/A, Galileo E1
  C or B, BeiDou B1I (D1 and D2) or B1C (pilot, data), QZSS L1 C/A and GLONASS L1OF with its
  frequency channel (``messages.RAWX_SIGNALS``; RAWX version 0, u-blox 8, by gnssId,
  ``messages.RAWX_SIGNALS_V0``). One observation per satellite: the first of
  ``core.gnss.signals.PREFERRED_SIGNALS`` the receiver reports. An epoch with no such signal
  is still issued. pr/cp values whose valid bit is clear are NaN with ``pr_valid``/``cp_valid``
  False. Standard deviations: pr 0.01 * 2^n m, cp 0.004 * n cycles (n = 15: invalid -> NaN),
  Doppler 0.002 * 2^n Hz. ``lock_time_s`` is the locktime counter (ms, saturating at 64.5 s).
  ``half_cycle_resolved`` is trkStat bit 2. The phases are the receiver's, for every system
  alike (u-blox documents no per-system convention; RTKLIB's +0.5 cycle on BeiDou GEO phases
  is not applied, docs/gnss-drivers.md). ``slip`` (loss of lock since the last epoch) is
  derived, RAWX has no such flag: it is set when the lock time is shorter than the time since
  this satellite's signal last had a valid phase (the counter restarted in between), or when
  the subHalfCyc bit changed under continued lock (the receiver moved the phase by half a
  cycle; a change of halfCyc alone moves nothing). The first valid phase of a signal is no slip.
* RXM-SFRBX -> :class:`core.frames.KeplerEphemeris` of the emitted systems when a set is
  complete (``messages.SFRBX_MESSAGES``): GPS and QZSS LNAV (:mod:`drivers.gnss.lnav`; the full
  week comes from the latest RAWX week of the same stream, before any RAWX: ``week_hint``, else
  the 2019-2038 roll-over era), Galileo I/NAV (:mod:`drivers.gnss.galileo_inav`), BeiDou D1/D2
  (:mod:`drivers.gnss.beidou_d1d2`) and B-CNAV1 (:mod:`drivers.gnss.beidou_cnav1`). Each kind
  is counted (``sfrbx_<kind>``); the subframes of other signals (GPS CNAV, Galileo F/NAV and
  E6, BeiDou B-CNAV2, SBAS, GLONASS strings) and of systems not emitted are counted and dropped
  on their first bytes, before any decoding.
* NAV-PVT with gnssFixOK and a 2D/3D fix -> :class:`core.frames.ReceiverPosition`.
* ACK-ACK / ACK-NAK -> :class:`drivers.gnss.ubx.records.UbxAck`; while a configuration runs
  they go to its reply queue instead (``parser.replies``, see :mod:`drivers.gnss.replies`).
* AID-EPH (the answer to the u-blox 8 poll, ``drivers.gnss.ubx.codec``) ->
  :class:`core.frames.KeplerEphemeris` (counted ``aid_eph``; an SV without ephemeris, ``how`` = 0
  or the 8-byte form, is counted ``aid_eph_empty``, unusable content ``aid_eph_bad``).

Other well-formed UBX messages are counted (``other_messages``) and dropped.

Counters per system (``gps``, ``galileo``, ``beidou``, ``qzss``, ``glonass``): ``obs_<name>``
satellites with an L1-band observation (summed over epochs, emitted or not) and
``ephemerides_<name>`` ephemerides issued from SFRBX; ``ephemerides`` is their sum.

The RAWX path works on the unpacked tuples of ``messages.RAWX_MEAS`` and builds objects only
for the satellites it keeps: a multi-band receiver sends three times more of the others.
"""

from __future__ import annotations

import math

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, SatObservation
from core.gnss.signals import PREFERRED_SIGNALS, SYSTEM_NAMES
from drivers.gnss.beidou_cnav1 import Cnav1Assembler
from drivers.gnss.beidou_d1d2 import BdsAssembler
from drivers.gnss.galileo_inav import InavAssembler
from drivers.gnss.lnav import LnavAssembler, LnavError
from drivers.gnss.replies import CONFIG_COUNTERS
from drivers.gnss.ubx.codec import (decode_ack, decode_aid_eph, decode_nav_pvt, decode_sfrbx,
                                    ephemeris_from_aid_eph, position_from_nav_pvt)
from drivers.gnss.ubx.framing import FRAMER_COUNTERS, UbxFramer
from drivers.gnss.ubx.messages import (AID_EPH_LENGTHS, CLS_ACK, CLS_AID, CLS_NAV, CLS_RXM,
                                       CP_STD_INVALID, GLONASS_FREQ_ID_OFFSET, GNSS_GLONASS,
                                       ID_ACK_ACK, ID_ACK_NAK, ID_AID_EPH, ID_NAV_PVT, ID_RXM_RAWX,
                                       ID_RXM_SFRBX, RAWX_HEAD_STRUCT, RAWX_MEAS_STRUCT,
                                       RAWX_SIGNALS, RAWX_SIGNALS_V0, SFRBX_HEAD_STRUCT,
                                       SFRBX_MESSAGES, SV_RANGE)
from drivers.gnss.ubx.records import AidEphRaw

_LOCK_TOLERANCE_MS = 10.0           # lock time vs measurement interval rounding allowance
ALL_SYSTEMS = ("G", "E", "C", "J", "R")
_NAMES = tuple(SYSTEM_NAMES[s] for s in ALL_SYSTEMS)
# signal preference rank per (system, signal): lower is better
_RANK = {(sys, sig): k for sys, sigs in PREFERRED_SIGNALS.items() for k, sig in enumerate(sigs)}
# SFRBX kind -> (system, assembler counter prefix used in the parser's counters)
_SFRBX_SYSTEM = {"lnav": "G", "qzss_lnav": "J", "inav": "E", "d1d2": "C", "cnav1": "C"}
_SFRBX_WORDS = {"lnav": (10,), "qzss_lnav": (10,), "inav": (8,), "d1d2": (10,), "cnav1": (3, 9, 19)}

PARSER_COUNTERS = (("rawx", "sfrbx", "nav_pvt", "acks", "naks", "other_messages", "epochs",
                    "other_signals", "glonass_unknown", "slips")
                   + tuple(f"obs_{n}" for n in _NAMES)
                   + tuple(f"sfrbx_{k}" for k in ("gps_l1", "qzss_l1", "galileo_inav", "beidou_d1d2",
                                                 "beidou_cnav1", "not_emitted", "other"))
                   + ("ephemerides",) + tuple(f"ephemerides_{n}" for n in _NAMES[:4])
                   + ("positions", "pvt_no_fix", "aid_eph", "aid_eph_empty", "aid_eph_bad"))
_SFRBX_COUNTER = {"lnav": "sfrbx_gps_l1", "qzss_lnav": "sfrbx_qzss_l1", "inav": "sfrbx_galileo_inav",
                  "d1d2": "sfrbx_beidou_d1d2", "cnav1": "sfrbx_beidou_cnav1"}


class _LockTracker:
    """Per-signal carrier lock state for deriving ``slip`` from the RAWX lock time (module docstring)."""

    def __init__(self):
        self._last: dict[tuple[str, str], tuple[float, int, int]] = {}   # (sv, signal) -> (t_s, locktime_ms, subHalfCyc)

    def slip(self, key: tuple[str, str], t_s: float, locktime_ms: int, half_bits: int) -> bool:
        prev = self._last.get(key)
        self._last[key] = (t_s, locktime_ms, half_bits)
        if prev is None:
            return False
        dt_ms = (t_s - prev[0]) * 1000.0
        if locktime_ms + _LOCK_TOLERANCE_MS < dt_ms:
            return True
        return half_bits != prev[2]


class UbxParser(UbxFramer):
    """Incremental UBX parser producing typed frames (see the module docstring).

    ``systems``: the RINEX letters whose observations and ephemerides are emitted (all of
    G E C J R by default); the others are still counted.
    """

    def __init__(self, receiver_id: str = "a", week_hint: int | None = None,
                 systems: tuple[str, ...] = ALL_SYSTEMS):
        unknown = [s for s in systems if s not in ALL_SYSTEMS]
        if unknown:
            raise ValueError(f"unknown system letter(s) {unknown}; known: {' '.join(ALL_SYSTEMS)}")
        self.receiver_id = receiver_id
        self.systems = frozenset(systems)
        # full GPS week for LNAV subframes until a RAWX gives it (a log with SFRBX only)
        self._week: int | None = week_hint
        self._locks = _LockTracker()
        self.lnav = LnavAssembler()
        self.qzss_lnav = LnavAssembler(system="J")
        self.inav = InavAssembler()
        self.bds = BdsAssembler()
        self.cnav1 = Cnav1Assembler()
        self.replies = None                       # a drivers.gnss.replies.ReplyQueue while configuring
        self.config_status: dict = {}
        counters = dict.fromkeys(FRAMER_COUNTERS, 0)
        counters.update(dict.fromkeys(PARSER_COUNTERS, 0))
        for asm, prefix in self._assemblers():
            counters.update({prefix + k: v for k, v in asm.counters.items() if k != "ephemerides"})
        counters.update(dict.fromkeys(CONFIG_COUNTERS, 0))
        super().__init__(counters)

    def _assemblers(self):
        return ((self.lnav, ""), (self.qzss_lnav, "qzss_"), (self.inav, ""), (self.bds, ""), (self.cnav1, ""))

    @property
    def week(self) -> int | None:
        """The latest full GPS week seen in a RAWX (resolves the 10-bit LNAV week)."""
        return self._week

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
                self._subframe(payload, t_rx_ns, out)
            elif cls == CLS_NAV and mid == ID_NAV_PVT:
                raw = decode_nav_pvt(payload)
                c["nav_pvt"] += 1
                if raw.flags & 1 and raw.fix_type in (2, 3, 4) and not raw.flags3 & 1:
                    out.append(position_from_nav_pvt(raw, self.receiver_id, t_rx_ns))
                    c["positions"] += 1
                else:
                    c["pvt_no_fix"] += 1
            elif cls == CLS_ACK and mid in (ID_ACK_ACK, ID_ACK_NAK):
                frame = decode_ack(mid, payload, t_rx_ns)
                c["acks" if frame.ack else "naks"] += 1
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
        """RAWX payload -> epoch of the L1-band signals (None: count field and length disagree)."""
        c = self.counters
        tow, week, _, num, rec_stat, version, _ = RAWX_HEAD_STRUCT.unpack_from(payload, 0)
        if len(payload) != RAWX_HEAD_STRUCT.size + RAWX_MEAS_STRUCT.size * num:
            return None
        self._week = week
        t_abs = week * SECONDS_PER_WEEK + tow
        best: dict[str, tuple] = {}               # sv -> (rank, system, signal, k, row), first-seen order
        for row in RAWX_MEAS_STRUCT.iter_unpack(payload[RAWX_HEAD_STRUCT.size:]):
            gnss, sv, sig, freq = row[3], row[4], row[5], row[6]
            kind = RAWX_SIGNALS.get((gnss, sig)) if version else RAWX_SIGNALS_V0.get(gnss)
            if kind is None:
                continue
            system, signal = kind
            lo, hi = SV_RANGE[system]
            k = None
            if gnss == GNSS_GLONASS:
                k = freq - GLONASS_FREQ_ID_OFFSET
                if not (lo <= sv <= hi and -7 <= k <= 6):
                    c["glonass_unknown"] += 1
                    continue
            elif not lo <= sv <= hi:
                continue
            name = f"{system}{sv:02d}"
            rank = _RANK.get((system, signal), 99)
            old = best.get(name)
            if old is None or rank < old[0]:
                best[name] = (rank, system, signal, k, row)
        sats = []
        for name, (_, system, signal, k, row) in best.items():
            c["obs_" + SYSTEM_NAMES[system]] += 1
            if system not in self.systems:
                continue
            pr, cp, do, _, sv, _, _, lock_ms, cno, pr_std, cp_std, do_std, trk, _ = row
            pr_ok, cp_ok = bool(trk & 1), bool(trk & 2)
            slip = False
            if cp_ok:
                slip = self._locks.slip((name, signal), t_abs, lock_ms, trk & 0x08)
                c["slips"] += slip
            cp_std &= 0x0F
            sats.append(SatObservation(
                prn=sv, pseudorange_m=pr if pr_ok else math.nan, carrier_phase_cyc=cp if cp_ok else math.nan,
                doppler_hz=do, cn0_dbhz=float(cno), lock_time_s=lock_ms * 1e-3,
                pr_valid=pr_ok, cp_valid=cp_ok, half_cycle_resolved=bool(trk & 4), slip=slip,
                pr_std_m=0.01 * 2.0 ** (pr_std & 0x0F),
                cp_std_cyc=math.nan if cp_std == CP_STD_INVALID else 0.004 * cp_std,
                doppler_std_hz=0.002 * 2.0 ** (do_std & 0x0F), system=system, signal=signal, glonass_k=k))
        c["other_signals"] += num - len(best)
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

    def _subframe(self, payload: bytes, t_rx_ns: int, out: list) -> None:
        """An SFRBX payload: the navigation messages of ``messages.SFRBX_MESSAGES`` of the emitted
        systems are decoded and assembled, the others counted."""
        c = self.counters
        if len(payload) != SFRBX_HEAD_STRUCT.size + 4 * payload[4]:
            raise ValueError(f"SFRBX payload of {len(payload)} bytes for {payload[4]} words")
        gnss_id, sv_id, sig_id, num_words = payload[0], payload[1], payload[2], payload[4]
        c["sfrbx"] += 1
        kind = SFRBX_MESSAGES.get((gnss_id, sig_id))
        system = _SFRBX_SYSTEM.get(kind)
        if kind is None or num_words not in _SFRBX_WORDS[kind] or not SV_RANGE[system][0] <= sv_id <= SV_RANGE[system][1]:
            c["sfrbx_other"] += 1
            return
        c[_SFRBX_COUNTER[kind]] += 1
        if system not in self.systems:
            c["sfrbx_not_emitted"] += 1
            return
        words = decode_sfrbx(payload).words
        if kind == "lnav":
            asm, eph = self.lnav, self.lnav.push(sv_id, words, self._week, t_rx_ns)
        elif kind == "qzss_lnav":
            asm, eph = self.qzss_lnav, self.qzss_lnav.push(sv_id, words, self._week, t_rx_ns)
        elif kind == "inav":
            asm, eph = self.inav, self.inav.push(sv_id, words, t_rx_ns)
        elif kind == "d1d2":
            asm, eph = self.bds, self.bds.push(sv_id, words, t_rx_ns)
        else:
            asm, eph = self.cnav1, self.cnav1.push(sv_id, words, t_rx_ns)
        prefix = "qzss_" if asm is self.qzss_lnav else ""
        c.update({prefix + k: v for k, v in asm.counters.items() if k != "ephemerides"})
        if eph is not None:
            c["ephemerides"] += 1
            c["ephemerides_" + SYSTEM_NAMES[eph.system]] += 1
            out.append(eph)
