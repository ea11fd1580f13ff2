"""A real receiver's recorded epochs made ready for its simulated device (``sim.dataset_source``).

RINEX observations lack what a u-blox RXM-RAWX carries besides the measurements; the mapping
(docs/simulator.md, "Real recordings on the ports", gives it with its sources):

* **lock time**: RINEX has none. A satellite's carrier lock starts at its first epoch in the file,
  again at an epoch whose phase has LLI bit 0 (loss of lock since the previous epoch), and again
  when the satellite was missing from the previous epoch's record (not tracked). An epoch whose
  phase field is blank but whose code is there (still tracked, phase not valid: cpValid = 0)
  without LLI does not restart it. The RAWX ``locktime`` is then the time since the lock start
  (1 ms, saturating at 64.5 s, ``drivers.gnss.ubx.codec.rawx_from_epoch``): a u-blox receiver
  tells a loss of lock only by that counter starting again (RTKLIB's u-blox decoder sets LLI
  bit 0 when it is 0 or went down).
* **half cycles**: LLI bit 1 (half-cycle ambiguity possible) clears ``halfCyc`` (trkStat bit 2,
  "half cycle valid"), as RTKLIB maps halfCyc = 0 to LLI bit 1. ``subHalfCyc`` (bit 3) stays 0: a
  RINEX phase says nothing of a half cycle the receiver subtracted.
* **standard deviations**: RINEX has none; the RAWX carries fixed values (:data:`PR_STD_M`,
  :data:`CP_STD_CYC`, :data:`DOPPLER_STD_HZ`, typical u-blox values at good C/N0). The daemon
  does not use them.
* C/N0 is the S observable (dB-Hz), rounded to 1 dB-Hz on the wire; Doppler becomes float32;
  pseudorange and carrier phase are float64 as in RINEX, so they reach the daemon unchanged.

Besides: each epoch's own position solution (``core.gnss.spp`` from its pseudoranges and the
navigation file; NAV-PVT / PBN) with its clock bias, and the elevation and azimuth of every
satellite with an ephemeris (which satellites the device sends subframes of, the Ashtech MCA
fields).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from core.constants import C_MPS
from core.frames import GnssEpoch, ReceiverPosition
from core.gnss.orbit import EphemerisStore
from core.gnss.spp import spp
from sim.dataset import gps_seconds

PR_STD_M = 0.32              # prStdev index 5 (0.01 * 2^5 m)
CP_STD_CYC = 0.008           # cpStdev index 2 (0.004 cycles per step)
DOPPLER_STD_HZ = 0.032       # doStdev index 4 (0.002 * 2^4 Hz)


@dataclass(frozen=True)
class PlayedEpoch:
    """One recorded epoch of one receiver, as its simulated device is given it."""

    t_gps_s: float                                   # week * 604800 + tow of the time tag
    epoch: GnssEpoch                                 # with lock times and standard deviations
    position: ReceiverPosition                       # the receiver's own solution
    el_az_deg: dict[str, tuple[float, float]]        # sv -> elevation, azimuth
    clock_s: float                                   # receiver clock offset (NaN: no solution)
    lli_slips: tuple[str, ...]                       # satellites whose phase has LLI bit 0


def with_lock_times(epochs: list[GnssEpoch]) -> list[GnssEpoch]:
    """The epochs (one receiver, time order) with ``lock_time_s`` and the standard deviations of
    the module docstring."""
    start: dict[str, float] = {}
    previous: set[str] = set()
    out = []
    for e in epochs:
        t = gps_seconds(e.gps_week, e.tow_s)
        sats = []
        for s in e.sats:
            if s.sv not in previous or (s.slip and s.cp_valid):
                start[s.sv] = t
            sats.append(dataclasses.replace(s, lock_time_s=t - start[s.sv], pr_std_m=PR_STD_M,
                                            cp_std_cyc=CP_STD_CYC, doppler_std_hz=DOPPLER_STD_HZ))
        previous = {s.sv for s in e.sats}
        out.append(dataclasses.replace(e, sats=tuple(sats)))
    return out


def played_epochs(epochs: list[GnssEpoch], store: EphemerisStore, approx_ecef_m=None) -> list[PlayedEpoch]:
    """Every epoch of one receiver made ready to play (module docstring). ``approx_ecef_m`` (the
    RINEX header position) stands in for the position solution where there is none."""
    out = []
    x0 = approx_ecef_m
    el_az: dict[str, tuple[float, float]] = {}
    for e in with_lock_times(epochs):
        sol = spp(e, store, x0_ecef_m=x0)
        clock_s = math.nan
        if sol.ok:
            x0 = sol.pos_ecef_m
            clock_s = sol.clock_bias_m / C_MPS
        if sol.el_rad:
            el_az = {sv: (math.degrees(sol.el_rad[sv]), math.degrees(sol.az_rad[sv]) % 360.0) for sv in sol.el_rad}
        pos = x0 if x0 is not None else (0.0, 0.0, 0.0)
        position = ReceiverPosition(e.receiver_id, e.tow_s, tuple(float(v) for v in pos),
                                    clock_bias_m=clock_s * C_MPS)
        tracked = {s.sv for s in e.sats}
        out.append(PlayedEpoch(gps_seconds(e.gps_week, e.tow_s), e, position,
                               {sv: v for sv, v in el_az.items() if sv in tracked}, clock_s,
                               tuple(s.sv for s in e.sats if s.slip and s.cp_valid)))
    return out
