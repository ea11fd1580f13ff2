"""Double differences of L1-band phase and code between receivers a (master) and b (slave):
GPS L1 C/A, Galileo E1, BeiDou B1I (or B1C), QZSS L1 C/A.

Sign convention (so that the paper's eq. (1) holds with the baseline r from antenna a to b, in
ENU metres, and e_i the unit vector from the antennas to satellite i)::

    SD_i  = obs_a,i - obs_b,i                      (single difference, master minus slave)
    DD_i  = SD_i - SD_M                            (M = reference satellite, the paper's "main")
    phase:  DD_i = (e_i - e_M)^T r / lambda_i + N_iM   # eq. (1), eq. (24) rows
    code:   DD_i = (e_i - e_M)^T r

Systems and references. Differences are formed within a *group* of satellites against the
group's own reference satellite M: each system is a group ("G", "E", "C", "J"), so every row has
one wavelength (``wavelength_m``; B1I 0.1920 m, the others 0.1903 m) and receiver biases that
differ between systems cancel. With ``inter_system = true`` GPS, Galileo and QZSS (one carrier,
1575.42 MHz) form one group "GEJ" with one reference: right only when both receivers are the
same model (their inter-system biases are then equal and cancel; Odijk & Teunissen 2013), so it
is off by default. GLONASS (FDMA) never enters: its DD ambiguities are not integers without
inter-frequency bias handling. ``systems`` (configuration names) chooses the systems used; the
point solution uses the same ones. A satellite enters only when both receivers report the same
signal code for it (E1C against E1B would carry a quarter/half cycle).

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

from dataclasses import dataclass, field
import math

import numpy as np

from core.constants import C_MPS, LAMBDA_L1_M as _LAMBDA_L1_M
from core.frames import GnssEpoch, SatObservation
from core.geodesy import enu_rotation
from core.gnss.orbit import EphemerisStore
from core.gnss.signals import FIXABLE_SYSTEMS, SYSTEM_LETTERS, systems_from_names, wavelength_m
from core.params import ParamError, check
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
    systems: tuple[str, ...] = ("gps", "galileo", "beidou", "qzss")   # any subset, any order
    inter_system: bool = False           # GPS, Galileo, QZSS against one reference (same receiver model)
    # per-system factor on sigma_phase_cyc (e.g. {"beidou": 1.7}); absent systems: 1. Empty by
    # default: the phase noise of each system is a property of the receivers and the site
    sigma_phase_scale: dict[str, float] = field(default_factory=dict)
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
        try:
            systems_from_names(list(self.systems))
        except ValueError as e:
            raise ParamError("systems", str(e)) from None
        check(isinstance(self.sigma_phase_scale, dict) and all(
            k in SYSTEM_LETTERS and SYSTEM_LETTERS[k] in FIXABLE_SYSTEMS and isinstance(v, (int, float))
            and 0.1 <= v <= 10.0 for k, v in self.sigma_phase_scale.items()),
              "sigma_phase_scale", "a table of gps, galileo, beidou, qzss -> factors in 0.1..10")

    @property
    def system_letters(self) -> tuple[str, ...]:
        """The systems used, as RINEX letters in the order G, E, C, J."""
        return systems_from_names(list(self.systems))

    def group_of(self, system: str) -> str:
        """The reference group of a system: itself, or "GEJ" for G, E, J with ``inter_system``."""
        if self.inter_system and system in "GEJ":
            return "".join(q for q in "GEJ" if q in self.system_letters)
        return system


@dataclass(frozen=True)
class DdEpoch:
    """One epoch of double differences; arrays are ordered like ``svs`` (references excluded).

    ``refs`` maps each group (a system letter, or "GEJ" with inter-system differences) to its
    reference satellite; ``row_ref[i]`` is the reference of row i. The covariances are
    block-diagonal over the groups (rows of one group correlate through their reference)."""

    week: int
    tow_s: float                     # master receiver time tag
    t_gps_s: float                   # master's true GPS time of week of measurement (tag - dt_a)
    refs: dict                       # group -> reference sv ("G" -> "G13")
    prev_refs: dict                  # group -> previous reference, for groups whose reference changed here
    ref_slips: frozenset             # groups whose reference satellite slipped (all their N_iM changed)
    svs: tuple[str, ...]             # the rows: every non-reference satellite, sorted
    row_ref: tuple[str, ...]         # the reference satellite of each row
    wavelength_m: np.ndarray         # (n,) carrier wavelength of each row
    phase_cyc: np.ndarray            # (n,) DD carrier phase, cycles of the row's wavelength
    code_m: np.ndarray               # (n,) DD pseudorange, m
    h_cyc_per_m: np.ndarray          # (n, 3) (e_i - e_M)^T / lambda_i, ENU          eq. (24)
    cov_phase_cyc2: np.ndarray       # (n, n) correlated DD phase covariance
    cov_code_m2: np.ndarray          # (n, n) correlated DD code covariance
    slip: np.ndarray                 # (n,) bool: ambiguity N_iM may have changed since last epoch
    el_rad: np.ndarray               # (n,)
    az_rad: np.ndarray               # (n,)
    los_enu: np.ndarray              # (n, 3) unit vectors antenna -> satellite
    ref_el_rad: dict                 # reference sv -> its elevation
    ref_los_enu: dict                # reference sv -> its (3,) unit vector
    master_ecef_m: np.ndarray        # SPP of a: origin of the ENU frame
    lat_rad: float
    lon_rad: float
    clock_a_s: float
    clock_b_s: float
    align_s: float                   # t_a - t_b: time b's observations were shifted by
    tracked: dict = field(default_factory=dict)   # system -> satellites both receivers track (any system)

    @property
    def n(self) -> int:
        return len(self.svs)

    def index(self, sv: str) -> int:
        return self.svs.index(sv)

    def group_of_row(self, i: int) -> str:
        ref = self.row_ref[i]
        return next(g for g, r in self.refs.items() if r == ref)

    def satellites_by_system(self) -> dict[str, int]:
        """Satellites in the double differences (references included) per system letter."""
        out: dict[str, int] = {}
        for sv in self.svs + tuple(self.refs.values()):
            out[sv[0]] = out.get(sv[0], 0) + 1
        return dict(sorted(out.items()))


def dd_covariance(var_sd: np.ndarray, var_sd_ref, row_ref=None) -> np.ndarray:
    """DD covariance D diag(sd) D^T for DD_i = SD_i - SD_M(i): diag(var_i) + var_M where rows i
    and j share the reference M, else 0. One reference: ``var_sd_ref`` a number and no
    ``row_ref``; several: ``var_sd_ref[i]`` the variance of row i's reference, ``row_ref[i]`` its
    name."""
    if row_ref is None:
        return np.diag(var_sd) + var_sd_ref
    same = np.array([[a == b for b in row_ref] for a in row_ref], dtype=bool).reshape(len(row_ref), -1)
    return np.diag(var_sd) + np.where(same, np.asarray(var_sd_ref, dtype=float)[:, None], 0.0)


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
    signal: str


class SlipDetector:
    """Carrier continuity of one receiver. :meth:`update` returns {sv: reason} of broken phases.

    The phase-minus-Doppler test compares each satellite with the median over the receiver's
    satellites (the clock term, common to all in metres): values in cycles are scaled to L1
    cycles (lambda_i / lambda_L1, exactly 1 on 1575.42 MHz) for the median and back for the
    threshold. A satellite whose signal code changed is a slip ("signal")."""

    def __init__(self, max_gap_s: float, threshold_cyc: float):
        self.max_gap_s = max_gap_s
        self.threshold_cyc = threshold_cyc
        self._tracks: dict[str, _Track] = {}
        self.counts: dict[str, int] = {}

    def update(self, epoch: GnssEpoch, clock_s: float = math.nan, systems=None) -> dict[str, str]:
        """Check the epoch against the previous phases; ``clock_s`` is the receiver clock offset
        (from the point solution) so that clock jumps do not look like slips: the prediction
        uses the true elapsed time ``d(tag) - d(clock)``. ``systems`` (letters; None: G, E, C, J)
        are the satellites followed."""
        t = epoch.gps_week * 604800.0 + epoch.tow_s
        slips: dict[str, str] = {}
        pmd: dict[str, tuple[float, float]] = {}
        new_tracks: dict[str, _Track] = {}
        systems = "GECJ" if systems is None else systems
        for s in epoch.sats:
            if s.system not in systems or not (s.cp_valid and math.isfinite(s.carrier_phase_cyc)):
                continue
            sv = s.sv
            new_tracks[sv] = _Track(t, clock_s, s.carrier_phase_cyc, s.doppler_hz, s.lock_time_s,
                                    s.half_cycle_resolved, s.signal)
            old = self._tracks.get(sv)
            if old is None:
                continue
            dt = t - old.t_s
            reason = self._reason(s, old, dt)
            if reason:
                slips[sv] = reason
            elif math.isfinite(s.doppler_hz) and math.isfinite(old.doppler_hz):
                dt_true = dt - (clock_s - old.clock_s) if math.isfinite(clock_s - old.clock_s) else dt
                k = wavelength_m(s.system, s.signal) / _LAMBDA_L1_M          # L1 cycles per cycle
                pmd[sv] = ((s.carrier_phase_cyc - old.phase_cyc) + 0.5 * (s.doppler_hz + old.doppler_hz) * dt_true) * k, k
        if pmd:
            vals = np.array([v for v, _ in pmd.values()])
            common = float(np.median(vals)) if len(vals) >= 3 else 0.0
            for sv, (v, k) in pmd.items():
                if abs(v - common) / k > self.threshold_cyc:
                    slips[sv] = "doppler"
        for sv, reason in slips.items():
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
        if s.signal != old.signal:
            return "signal"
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
        self.systems = params.system_letters
        self.slip_a = SlipDetector(params.max_gap_s, params.slip_threshold_cyc)
        self.slip_b = SlipDetector(params.max_gap_s, params.slip_threshold_cyc)
        self.refs: dict[str, str] = {}          # group -> reference sv
        self._last_svs: set[str] = set()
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
        systems = self.systems
        ta = epoch_a.gps_week * 604800.0 + epoch_a.tow_s
        tb = epoch_b.gps_week * 604800.0 + epoch_b.tow_s
        # The slip detectors see every epoch (with clocks when known) to stay continuous.
        if abs(ta - tb) > p.max_tag_offset_s:
            self.slip_a.update(epoch_a, systems=systems)
            self.slip_b.update(epoch_b, systems=systems)
            return self._reject(f"unpaired: time tags differ by {ta - tb:.3f} s")
        if spp_a is None:
            spp_a = spp(epoch_a, self.store, p.spp, self._x0, systems=systems)
        self.last_spp = spp_a
        if not spp_a.ok:
            self.slip_a.update(epoch_a, systems=systems)
            self.slip_b.update(epoch_b, systems=systems)
            return self._reject(f"spp: {spp_a.reason}")
        self._x0 = spp_a.pos_ecef_m
        clk_b_m, nb = receiver_clock(epoch_b, self.store, spp_a.pos_ecef_m, p.spp, system=spp_a.clock_system)
        dt_a, dt_b = spp_a.clock_bias_s, clk_b_m / C_MPS
        slips_a = self.slip_a.update(epoch_a, dt_a, systems)
        slips_b = self.slip_b.update(epoch_b, dt_b, systems)
        if nb == 0:
            return self._reject("clock_b: no usable satellite on b")
        align = (epoch_a.tow_s - dt_a) - (epoch_b.tow_s - dt_b) + (epoch_a.gps_week - epoch_b.gps_week) * 604800.0

        rot = enu_rotation(spp_a.lat_rad, spp_a.lon_rad)
        mask = math.radians(p.elevation_mask_deg)
        cand = {}
        tracked: dict[str, int] = {}
        b_by_sv = {s.sv: s for s in epoch_b.sats}
        for sa in epoch_a.sats:
            sv = sa.sv
            sb = b_by_sv.get(sv)
            if sb is None:
                continue
            tracked[sa.system] = tracked.get(sa.system, 0) + 1
            if sa.system not in systems or sv not in spp_a.el_rad or sb.signal != sa.signal:
                continue
            if not (sa.cp_valid and sb.cp_valid and sa.pr_valid and sb.pr_valid):
                continue
            if not (sa.half_cycle_resolved and sb.half_cycle_resolved):
                continue
            if p.cn0_mask_dbhz > 0.0 and not (min(sa.cn0_dbhz, sb.cn0_dbhz) >= p.cn0_mask_dbhz):
                continue
            el = spp_a.el_rad[sv]
            if el < mask:
                continue
            lam = wavelength_m(sa.system, sa.signal)
            rate_b = sb.doppler_hz                 # cycles/s, positive when approaching
            if not math.isfinite(rate_b):
                st = spp_a.sats[sv]                # fallback: geometric rate, static antenna
                rate_b = -float(st.vel_mps @ spp_a.los_ecef[sv]) / lam
            # eq. (1) needs both receivers at the same instant: move b to a's instant t_a.
            phase_b = sb.carrier_phase_cyc - rate_b * align
            code_b = sb.pseudorange_m - lam * rate_b * align
            cand[sv] = (sa.carrier_phase_cyc - phase_b, sa.pseudorange_m - code_b, el,
                        spp_a.az_rad[sv], rot @ spp_a.los_ecef[sv],
                        sv in slips_a or sv in slips_b or sv not in self._last_svs, lam, p.group_of(sa.system))
        # every group needs a reference and one more satellite
        by_group: dict[str, list[str]] = {}
        for sv, c in cand.items():
            by_group.setdefault(c[7], []).append(sv)
        groups = {g: m for g, m in by_group.items() if len(m) >= 2}
        used = [sv for m in groups.values() for sv in m]
        if len(used) < 2:
            self._last_svs = set(cand)
            return self._reject(f"satellites: {len(cand)} common usable satellites (need 2 of one system)")

        keep_el = mask + math.radians(p.ref_hysteresis_deg)
        prev_refs, refs = {}, {}
        for g in sorted(groups):
            members = groups[g]
            ref = self.refs.get(g)
            if ref not in members or cand[ref][5] or cand[ref][2] < keep_el:
                clean = [q for q in members if not cand[q][5]] or members
                ref = min(clean, key=lambda q: (-cand[q][2], q))
            if self.refs.get(g) is not None and self.refs[g] != ref:
                prev_refs[g] = self.refs[g]
            refs[g] = ref
        # a group that disappears forgets its reference (as a single reference was replaced)
        self.refs = dict(refs)
        svs = tuple(sorted(q for q in used if q not in refs.values()))
        self._last_svs = set(cand)
        row_ref = tuple(refs[cand[q][7]] for q in svs)
        sd_phase = np.array([cand[q][0] for q in svs])
        sd_code = np.array([cand[q][1] for q in svs])
        el = np.array([cand[q][2] for q in svs])
        los = np.array([cand[q][4] for q in svs])
        lam = np.array([cand[q][6] for q in svs])
        r_phase = np.array([cand[m][0] for m in row_ref])
        r_code = np.array([cand[m][1] for m in row_ref])
        r_los = np.array([cand[m][4] for m in row_ref]).reshape(len(svs), 3)
        var_phase = 2.0 * (p.sigma_phase_cyc / np.sin(el)) ** 2     # SD: two receivers
        var_code = 2.0 * (p.sigma_code_m / np.sin(el)) ** 2
        ref_var = {m: (2.0 * (p.sigma_phase_cyc / math.sin(cand[m][2])) ** 2,
                       2.0 * (p.sigma_code_m / math.sin(cand[m][2])) ** 2) for m in refs.values()}
        if p.sigma_phase_scale:
            k2 = {SYSTEM_LETTERS[name]: float(v) ** 2 for name, v in p.sigma_phase_scale.items()}
            var_phase = var_phase * np.array([k2.get(q[0], 1.0) for q in svs])
            ref_var = {m: (v[0] * k2.get(m[0], 1.0), v[1]) for m, v in ref_var.items()}
        var_phase_ref = np.array([ref_var[m][0] for m in row_ref])
        var_code_ref = np.array([ref_var[m][1] for m in row_ref])
        self.last_reason = ""
        return DdEpoch(
            week=epoch_a.gps_week, tow_s=epoch_a.tow_s, t_gps_s=epoch_a.tow_s - dt_a,
            refs=refs, prev_refs=prev_refs,
            ref_slips=frozenset(g for g, m in refs.items() if cand[m][5]),
            svs=svs, row_ref=row_ref, wavelength_m=lam,
            phase_cyc=sd_phase - r_phase, code_m=sd_code - r_code,
            h_cyc_per_m=(los - r_los) / lam[:, None],                              # eq. (24)
            cov_phase_cyc2=dd_covariance(var_phase, var_phase_ref, row_ref),
            cov_code_m2=dd_covariance(var_code, var_code_ref, row_ref),
            slip=np.array([cand[q][5] for q in svs], dtype=bool),
            el_rad=el, az_rad=np.array([cand[q][3] for q in svs]),
            los_enu=los, ref_el_rad={m: cand[m][2] for m in refs.values()},
            ref_los_enu={m: cand[m][4] for m in refs.values()}, master_ecef_m=spp_a.pos_ecef_m,
            lat_rad=spp_a.lat_rad, lon_rad=spp_a.lon_rad, clock_a_s=dt_a, clock_b_s=dt_b,
            align_s=align, tracked=dict(sorted(tracked.items())))
