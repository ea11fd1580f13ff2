"""Double differences of GPS L1 C/A phase and code between receivers a (master) and b (slave).

Sign convention (so that the paper's eq. (1) holds with the baseline r from antenna a to b, in
ENU metres, and e_i the unit vector from the antennas to satellite i)::

    SD_i  = obs_a,i - obs_b,i                      (single difference, master minus slave)
    DD_i  = SD_i - SD_M                            (M = reference satellite, the paper's "main")
    phase:  DD_i = (e_i - e_M)^T r / lambda + N_iM     # eq. (1), eq. (24) rows
    code:   DD_i = (e_i - e_M)^T r

Usage::

    builder = DdBuilder(store, DdParams())
    dd = builder.build(epoch_a, epoch_b)          # DdEpoch, or None (reason in builder.last_reason)

:meth:`DdBuilder.build` runs the single point solution of a (line-of-sight vectors, ENU frame at
a, receiver clock), the clock of b at a's position, the cycle-slip detectors of both receivers
(always, so their history stays continuous), aligns b's measurements to a's true measurement
instant with b's Doppler (receivers whose clocks are not steered sample at different GPS instants;
0.5 ms apart on the Septentrio pair, which is 0.4 m of range change), applies the elevation and
C/N0 masks, picks or keeps the reference satellite, and forms the DDs with their correlated
covariance.

Cycle slips (per receiver, :class:`SlipDetector`): receiver loss-of-lock flag (RINEX LLI bit 0,
UBX lock-time reset), lock time that went down or grew less than the elapsed time, a half-cycle
flag that was unresolved (the satellite is left out while unresolved and its ambiguity restarts
once resolved), a data gap longer than ``max_gap_s``, and the phase-minus-Doppler prediction test
``|dphi + (D_prev + D)/2 dt - common| > slip_threshold_cyc``, with dt the true elapsed time (tag
difference minus receiver clock change, so a clock jump shifts no prediction) and ``common`` the
median over the receiver's satellites (the clock term, common to all).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from core.constants import C_MPS, LAMBDA_L1_M
from core.frames import GnssEpoch, SatObservation
from core.geodesy import enu_rotation
from core.gnss.orbit import EphemerisStore
from core.params import check
from core.gnss.spp import SppParams, SppSolution, receiver_clock, spp

__all__ = ["DdParams", "DdEpoch", "DdBuilder", "SlipDetector", "pair_epochs", "dd_covariance"]


@dataclass(frozen=True)
class DdParams:
    elevation_mask_deg: float = 10.0
    cn0_mask_dbhz: float = 25.0
    # Undifferenced zenith sigmas, sigma(el) = sigma / sin(el). The Septentrio pair fits 0.003
    # cycles and 0.12 m (docs/gnss-core.md); the defaults leave room for u-blox class receivers.
    sigma_phase_cyc: float = 0.004
    sigma_code_m: float = 0.3
    max_tag_offset_s: float = 0.05       # a and b epochs whose time tags differ more are not paired
    max_gap_s: float = 2.5               # longer phase gap: ambiguity restarts
    slip_threshold_cyc: float = 1.0      # phase-minus-Doppler test threshold
    ref_hysteresis_deg: float = 5.0      # keep the reference while above mask + this
    spp: SppParams = SppParams()

    def __post_init__(self):
        check(-5.0 <= self.elevation_mask_deg < 60.0, "elevation_mask_deg", "-5..60 deg")
        check(0.0 <= self.cn0_mask_dbhz < 60.0, "cn0_mask_dbhz", "0..60 dB-Hz")
        check(1e-4 <= self.sigma_phase_cyc <= 0.5, "sigma_phase_cyc", "1e-4..0.5 cycles")
        check(1e-3 <= self.sigma_code_m <= 50.0, "sigma_code_m", "1e-3..50 m")
        check(0.0 <= self.max_tag_offset_s <= 0.5, "max_tag_offset_s", "0..0.5 s")
        check(0.0 < self.max_gap_s <= 600.0, "max_gap_s", "0..600 s")
        check(0.05 <= self.slip_threshold_cyc <= 100.0, "slip_threshold_cyc", "0.05..100 cycles")
        check(0.0 <= self.ref_hysteresis_deg <= 45.0, "ref_hysteresis_deg", "0..45 deg")


@dataclass(frozen=True)
class DdEpoch:
    """One epoch of double differences; arrays are ordered like ``prns`` (reference excluded)."""

    week: int
    tow_s: float                     # master receiver time tag
    t_gps_s: float                   # master's true GPS time of week of measurement (tag - dt_a)
    ref_prn: int
    prev_ref_prn: int | None         # the previous epoch's reference when it changed here, else None
    prns: tuple[int, ...]
    phase_cyc: np.ndarray            # (n,) DD carrier phase, cycles
    code_m: np.ndarray               # (n,) DD pseudorange, m
    h_cyc_per_m: np.ndarray          # (n, 3) (e_i - e_M)^T / lambda, ENU          eq. (24)
    cov_phase_cyc2: np.ndarray       # (n, n) correlated DD phase covariance
    cov_code_m2: np.ndarray          # (n, n) correlated DD code covariance
    slip: np.ndarray                 # (n,) bool: ambiguity N_iM may have changed since last epoch
    ref_slip: bool                   # the reference satellite itself slipped (all N_iM changed)
    el_rad: np.ndarray               # (n,)
    az_rad: np.ndarray               # (n,)
    ref_el_rad: float
    los_enu: np.ndarray              # (n, 3) unit vectors antenna -> satellite
    ref_los_enu: np.ndarray          # (3,)
    master_ecef_m: np.ndarray        # SPP of a: origin of the ENU frame
    lat_rad: float
    lon_rad: float
    clock_a_s: float
    clock_b_s: float
    align_s: float                   # t_a - t_b: time b's observations were shifted by

    @property
    def n(self) -> int:
        return len(self.prns)

    def index(self, prn: int) -> int:
        return self.prns.index(prn)


def dd_covariance(var_sd: np.ndarray, var_sd_ref: float) -> np.ndarray:
    """DD covariance D diag(sd) D^T for DD_i = SD_i - SD_M: diag(var_i) + var_M * 1 1^T."""
    return np.diag(var_sd) + var_sd_ref


def pair_epochs(epochs_a, epochs_b, max_offset_s: float = 0.05):
    """Pair two time-ordered epoch sequences by GPS time tag (week, tow); yields (a, b)."""
    ib = iter(epochs_b)
    b = next(ib, None)

    def t(e):
        return e.gps_week * 604800.0 + e.tow_s

    for a in epochs_a:
        while b is not None and t(b) < t(a) - max_offset_s:
            b = next(ib, None)
        if b is not None and abs(t(b) - t(a)) <= max_offset_s:
            yield a, b
            b = next(ib, None)


@dataclass
class _Track:
    t_s: float                    # time tag
    clock_s: float                # receiver clock offset at that tag (NaN if unknown)
    phase_cyc: float
    doppler_hz: float
    lock_time_s: float
    half_cycle_resolved: bool


class SlipDetector:
    """Carrier continuity of one receiver. :meth:`update` returns {prn: reason} of broken phases."""

    def __init__(self, max_gap_s: float, threshold_cyc: float):
        self.max_gap_s = max_gap_s
        self.threshold_cyc = threshold_cyc
        self._tracks: dict[int, _Track] = {}
        self.counts: dict[str, int] = {}

    def update(self, epoch: GnssEpoch, clock_s: float = math.nan) -> dict[int, str]:
        """Check the epoch against the previous phases; ``clock_s`` is the receiver clock offset
        (from the point solution) so that clock jumps do not look like slips: the prediction
        uses the true elapsed time ``d(tag) - d(clock)``."""
        t = epoch.gps_week * 604800.0 + epoch.tow_s
        slips: dict[int, str] = {}
        pmd: dict[int, float] = {}
        new_tracks: dict[int, _Track] = {}
        for s in epoch.sats:
            if not (s.cp_valid and math.isfinite(s.carrier_phase_cyc)):
                continue
            new_tracks[s.prn] = _Track(t, clock_s, s.carrier_phase_cyc, s.doppler_hz, s.lock_time_s,
                                       s.half_cycle_resolved)
            old = self._tracks.get(s.prn)
            if old is None:
                continue
            dt = t - old.t_s
            reason = self._reason(s, old, dt)
            if reason:
                slips[s.prn] = reason
            elif math.isfinite(s.doppler_hz) and math.isfinite(old.doppler_hz):
                dt_true = dt - (clock_s - old.clock_s) if math.isfinite(clock_s - old.clock_s) else dt
                pmd[s.prn] = (s.carrier_phase_cyc - old.phase_cyc) + 0.5 * (s.doppler_hz + old.doppler_hz) * dt_true
        if pmd:
            vals = np.array(list(pmd.values()))
            common = float(np.median(vals)) if len(vals) >= 3 else 0.0
            for prn, v in pmd.items():
                if abs(v - common) > self.threshold_cyc:
                    slips[prn] = "doppler"
        for prn, reason in slips.items():
            self.counts[reason] = self.counts.get(reason, 0) + 1
        # tracks not seen this epoch are kept (the gap test decides when they come back)
        self._tracks.update(new_tracks)
        return slips

    def _reason(self, s: SatObservation, old: _Track, dt: float) -> str:
        if dt <= 0.0:
            return "time"
        if dt > self.max_gap_s:
            return "gap"
        if s.slip:
            return "lli"
        if math.isfinite(s.lock_time_s) and math.isfinite(old.lock_time_s):
            # continuous lock grows by dt (or stays saturated); less than dt: lock began since
            if s.lock_time_s < old.lock_time_s or s.lock_time_s < 0.95 * dt:
                return "lock_time"
        if not old.half_cycle_resolved and s.half_cycle_resolved:
            return "half_cycle"
        return ""


class DdBuilder:
    """Builds :class:`DdEpoch` objects from matched master/slave epochs (see module docstring)."""

    def __init__(self, store: EphemerisStore, params: DdParams = DdParams()):
        self.store = store
        self.params = params
        self.slip_a = SlipDetector(params.max_gap_s, params.slip_threshold_cyc)
        self.slip_b = SlipDetector(params.max_gap_s, params.slip_threshold_cyc)
        self.ref_prn: int | None = None
        self._last_prns: set[int] = set()
        self.rejected: dict[str, int] = {}
        self.last_reason = ""
        self.last_spp: SppSolution | None = None
        self._x0 = None

    def _reject(self, reason: str):
        key = reason.split(":")[0]
        self.rejected[key] = self.rejected.get(key, 0) + 1
        self.last_reason = reason
        return None

    def build(self, epoch_a: GnssEpoch, epoch_b: GnssEpoch, spp_a: SppSolution | None = None) -> DdEpoch | None:
        p = self.params
        ta = epoch_a.gps_week * 604800.0 + epoch_a.tow_s
        tb = epoch_b.gps_week * 604800.0 + epoch_b.tow_s
        # The slip detectors see every epoch (with clocks when known) to stay continuous.
        if abs(ta - tb) > p.max_tag_offset_s:
            self.slip_a.update(epoch_a)
            self.slip_b.update(epoch_b)
            return self._reject(f"unpaired: time tags differ by {ta - tb:.3f} s")
        if spp_a is None:
            spp_a = spp(epoch_a, self.store, p.spp, self._x0)
        self.last_spp = spp_a
        if not spp_a.ok:
            self.slip_a.update(epoch_a)
            self.slip_b.update(epoch_b)
            return self._reject(f"spp: {spp_a.reason}")
        self._x0 = spp_a.pos_ecef_m
        clk_b_m, nb = receiver_clock(epoch_b, self.store, spp_a.pos_ecef_m, p.spp)
        dt_a, dt_b = spp_a.clock_bias_s, clk_b_m / C_MPS
        slips_a = self.slip_a.update(epoch_a, dt_a)
        slips_b = self.slip_b.update(epoch_b, dt_b)
        if nb == 0:
            return self._reject("clock_b: no usable satellite on b")
        align = (epoch_a.tow_s - dt_a) - (epoch_b.tow_s - dt_b) + (epoch_a.gps_week - epoch_b.gps_week) * 604800.0

        rot = enu_rotation(spp_a.lat_rad, spp_a.lon_rad)
        mask = math.radians(p.elevation_mask_deg)
        cand = {}
        for sa in epoch_a.sats:
            sb = epoch_b.sat(sa.sv)
            if sb is None or sa.prn not in spp_a.el_rad:
                continue
            if not (sa.cp_valid and sb.cp_valid and sa.pr_valid and sb.pr_valid):
                continue
            if not (sa.half_cycle_resolved and sb.half_cycle_resolved):
                continue
            if p.cn0_mask_dbhz > 0.0 and not (min(sa.cn0_dbhz, sb.cn0_dbhz) >= p.cn0_mask_dbhz):
                continue
            el = spp_a.el_rad[sa.prn]
            if el < mask:
                continue
            rate_b = sb.doppler_hz                 # cycles/s, positive when approaching
            if not math.isfinite(rate_b):
                st = spp_a.sats[sa.prn]            # fallback: geometric rate, static antenna
                rate_b = -float(st.vel_mps @ spp_a.los_ecef[sa.prn]) / LAMBDA_L1_M
            # eq. (1) needs both receivers at the same instant: move b to a's instant t_a.
            phase_b = sb.carrier_phase_cyc - rate_b * align
            code_b = sb.pseudorange_m - LAMBDA_L1_M * rate_b * align
            cand[sa.prn] = (sa.carrier_phase_cyc - phase_b, sa.pseudorange_m - code_b, el,
                            spp_a.az_rad[sa.prn], rot @ spp_a.los_ecef[sa.prn],
                            sa.prn in slips_a or sa.prn in slips_b or sa.prn not in self._last_prns)
        if len(cand) < 2:
            self._last_prns = set(cand)
            return self._reject(f"satellites: {len(cand)} common usable satellites (need 2)")

        prev_ref = self.ref_prn
        ref = prev_ref
        keep_el = mask + math.radians(p.ref_hysteresis_deg)
        if ref not in cand or cand[ref][5] or cand[ref][2] < keep_el:
            clean = [q for q in cand if not cand[q][5]] or list(cand)
            ref = max(clean, key=lambda q: (cand[q][2], -q))
        self.ref_prn = ref
        prns = tuple(sorted(q for q in cand if q != ref))
        self._last_prns = set(cand)
        r = cand[ref]
        sd_phase = np.array([cand[q][0] for q in prns])
        sd_code = np.array([cand[q][1] for q in prns])
        el = np.array([cand[q][2] for q in prns])
        los = np.array([cand[q][4] for q in prns])
        var_phase = 2.0 * (p.sigma_phase_cyc / np.sin(el)) ** 2     # SD: two receivers
        var_code = 2.0 * (p.sigma_code_m / np.sin(el)) ** 2
        var_phase_ref = 2.0 * (p.sigma_phase_cyc / math.sin(r[2])) ** 2
        var_code_ref = 2.0 * (p.sigma_code_m / math.sin(r[2])) ** 2
        self.last_reason = ""
        return DdEpoch(
            week=epoch_a.gps_week, tow_s=epoch_a.tow_s, t_gps_s=epoch_a.tow_s - dt_a,
            ref_prn=ref, prev_ref_prn=prev_ref if (prev_ref is not None and prev_ref != ref) else None,
            prns=prns, phase_cyc=sd_phase - r[0], code_m=sd_code - r[1],
            h_cyc_per_m=(los - r[4]) / LAMBDA_L1_M,                               # eq. (24)
            cov_phase_cyc2=dd_covariance(var_phase, var_phase_ref),
            cov_code_m2=dd_covariance(var_code, var_code_ref),
            slip=np.array([cand[q][5] for q in prns], dtype=bool), ref_slip=bool(r[5]),
            el_rad=el, az_rad=np.array([cand[q][3] for q in prns]), ref_el_rad=r[2],
            los_enu=los, ref_los_enu=r[4], master_ecef_m=spp_a.pos_ecef_m,
            lat_rad=spp_a.lat_rad, lon_rad=spp_a.lon_rad, clock_a_s=dt_a, clock_b_s=dt_b,
            align_s=align)
