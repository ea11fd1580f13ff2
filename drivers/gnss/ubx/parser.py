"""The UBX parser: checksummed frames (``framing.UbxFramer``) -> typed frames of ``core.frames``.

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
  :class:`core.frames.KeplerEphemeris` when a set is complete; the full week comes from the
  latest RAWX week of the same stream (before any RAWX: ``week_hint``, else the 2019-2038
  roll-over era). The subframes of other signals (GPS CNAV has the same gnssId, told apart by
  sigId) and systems are counted and dropped on their first bytes, before any decoding.
* NAV-PVT with gnssFixOK and a 2D/3D fix -> :class:`core.frames.ReceiverPosition`.
* ACK-ACK / ACK-NAK -> :class:`drivers.gnss.ubx.records.UbxAck`; while a configuration runs
  they go to its reply queue instead (``parser.replies``, see :mod:`drivers.gnss.replies`).
* AID-EPH (the answer to the u-blox 8 poll, ``drivers.gnss.ubx.codec``) ->
  :class:`core.frames.KeplerEphemeris` (counted ``aid_eph``; an SV without ephemeris, ``how`` = 0
  or the 8-byte form, is counted ``aid_eph_empty``, unusable content ``aid_eph_bad``).

Other well-formed UBX messages are counted (``other_messages``) and dropped.

The RAWX path works on the unpacked tuples of ``messages.RAWX_MEAS`` and builds objects only
for GPS L1 C/A: a multi-GNSS receiver sends ten times more of the others.
"""

from __future__ import annotations

import math

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, SatObservation
from drivers.gnss.lnav import LnavAssembler, LnavError
from drivers.gnss.replies import CONFIG_COUNTERS
from drivers.gnss.ubx.codec import (decode_ack, decode_aid_eph, decode_nav_pvt, decode_sfrbx,
                                    ephemeris_from_aid_eph, position_from_nav_pvt)
from drivers.gnss.ubx.framing import FRAMER_COUNTERS, UbxFramer
from drivers.gnss.ubx.messages import (AID_EPH_LENGTHS, CLS_ACK, CLS_AID, CLS_NAV, CLS_RXM,
                                       CP_STD_INVALID, GNSS_GPS, ID_ACK_ACK, ID_ACK_NAK,
                                       ID_AID_EPH, ID_NAV_PVT, ID_RXM_RAWX, ID_RXM_SFRBX,
                                       RAWX_HEAD_STRUCT, RAWX_MEAS_STRUCT, SFRBX_HEAD_STRUCT,
                                       SIG_GPS_L1CA)
from drivers.gnss.ubx.records import AidEphRaw, SfrbxRaw

_LOCK_TOLERANCE_MS = 10.0           # lock time vs measurement interval rounding allowance

PARSER_COUNTERS = ("rawx", "sfrbx", "nav_pvt", "acks", "naks", "other_messages", "epochs",
                   "gps_l1_obs", "other_signals", "slips", "sfrbx_gps_l1", "sfrbx_other",
                   "positions", "pvt_no_fix", "aid_eph", "aid_eph_empty", "aid_eph_bad")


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


class UbxParser(UbxFramer):
    """Incremental UBX parser producing typed frames (see the module docstring)."""

    def __init__(self, receiver_id: str = "a", week_hint: int | None = None):
        self.receiver_id = receiver_id
        # full GPS week for LNAV subframes until a RAWX gives it (a log with SFRBX only)
        self._week: int | None = week_hint
        self._locks = _LockTracker()
        self.lnav = LnavAssembler()
        self.replies = None                       # a drivers.gnss.replies.ReplyQueue while configuring
        self.config_status: dict = {}
        counters = dict.fromkeys(FRAMER_COUNTERS, 0)
        counters.update(dict.fromkeys(PARSER_COUNTERS, 0))
        counters.update(self.lnav.counters)
        counters.update(dict.fromkeys(CONFIG_COUNTERS, 0))
        super().__init__(counters)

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
        """RAWX payload -> epoch of the GPS L1 C/A signals (None: count field and length disagree)."""
        c = self.counters
        tow, week, _, num, rec_stat, _, _ = RAWX_HEAD_STRUCT.unpack_from(payload, 0)
        if len(payload) != RAWX_HEAD_STRUCT.size + RAWX_MEAS_STRUCT.size * num:
            return None
        self._week = week
        t_abs = week * SECONDS_PER_WEEK + tow
        sats = []
        for pr, cp, do, gnss, sv, sig, _, lock_ms, cno, pr_std, cp_std, do_std, trk, _ in \
                RAWX_MEAS_STRUCT.iter_unpack(payload[RAWX_HEAD_STRUCT.size:]):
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

    def _subframe(self, payload: bytes, t_rx_ns: int, out: list) -> None:
        """An SFRBX payload: GPS L1 C/A subframes are decoded and assembled, others counted."""
        c = self.counters
        if len(payload) != SFRBX_HEAD_STRUCT.size + 4 * payload[4]:
            raise ValueError(f"SFRBX payload of {len(payload)} bytes for {payload[4]} words")
        gnss_id, sv_id, sig_id = payload[0], payload[1], payload[2]
        if gnss_id != GNSS_GPS or sig_id != SIG_GPS_L1CA or not 1 <= sv_id <= 32:
            c["sfrbx"] += 1
            c["sfrbx_other"] += 1
            return
        raw: SfrbxRaw = decode_sfrbx(payload)
        c["sfrbx"] += 1
        c["sfrbx_gps_l1"] += 1
        eph = self.lnav.push(raw.sv_id, raw.words, self._week, t_rx_ns)
        c.update(self.lnav.counters)
        if eph is not None:
            out.append(eph)
