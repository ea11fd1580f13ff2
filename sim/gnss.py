"""L1-band observables of two receivers on a two-antenna bar (the GNSS compass): GPS L1 C/A,
Galileo E1, BeiDou B1I and QZSS L1 C/A, the systems of ``[gnss] systems`` (default GPS only),
each satellite on the first signal of ``core.gnss.signals.PREFERRED_SIGNALS`` with its own
carrier wavelength and code chip length.

Geometry. The site point is the rotation centre of the tripod head. Antenna a (master) sits at
``master_offset_m`` in body axes (default: half a baseline behind the centre, so the bar turns
about its middle) and antenna b (slave) ``baseline_m`` further along body x. The attitude at
each receiver's true sampling instant places both antennas; the baseline truth is
``r = x_b - x_a`` in local ENU at the master antenna (DESIGN.md).

Observables of receiver r for satellite s (signs as core/frames.py, RINEX)::

    P   = rho + c (dt_r - dt_s) + I + T + mp_code + e_code                      [m]
    Phi = (rho + c (dt_r - dt_s) - I + T + mp_phase) / lambda + N + h + e_phase [cycles]
    D   = -(rho' + c (dt_r' - dt_s')) / lambda + e_dopp                         [Hz]

``rho`` is the geometric range from the antenna at the true reception time to the satellite at
transmit time (light time and Earth rotation solved, core.gnss.orbit), ``dt_s`` the broadcast
satellite clock, ``I`` the ionosphere (``iono_scale`` x broadcast Klobuchar), ``T`` the
Saastamoinen troposphere (both from core.gnss.spp, so the daemon's models match up to
``iono_scale``), ``N`` an integer per satellite, receiver and lock (the receiver sets the phase
close to the pseudorange at lock, as u-blox does, plus a random integer in
+-``ambiguity_offset_max_cyc``), ``h`` an unresolved half cycle (optional).

Errors:

* thermal noise from the C/N0 of each signal: C/N0 = ``cn0_zenith_dbhz`` +
  ``cn0_elevation_db`` log10(sin el) + a per-satellite offset; phase
  sigma = sqrt(B_pll / C/N0 (1 + 1 / (2 T C/N0))) / (2 pi) cycles (PLL jitter), with a floor
  ``phase_floor_mm`` added in quadrature; code sigma from the DLL formula
  chip sqrt(B_dll d / (2 C/N0) (1 + 2 / (T C/N0 (2 - d)))); Doppler sigma scales with
  1 / sqrt(C/N0) from ``doppler_sd_hz`` at 45 dB-Hz (Kaplan & Hegarty, ch. 5, tracking-loop
  thermal noise);
* multipath: a first-order Gauss-Markov process per satellite and antenna (phase and code
  separately, correlation time ``multipath_tau_s``), scaled by 1/sin(el) from its zenith value;
* receiver clocks: offset and drift per receiver (a two-state random walk with white-FM ``h0``
  and random-walk-FM ``h_2``), kept within +-0.5 ms by 1 ms jumps (``clock_reset`` flag and the
  u-blox clkReset bit, phase and code jump together);
* events at scripted times: cycle slips (flagged or not), loss of single signals, full GNSS
  outages per receiver, and optional random slips;
* sampling instants: each receiver samples when its own clock reads an integer second, i.e. at
  true GPS time T - dt_r (as u-blox and Ashtech receivers without clock steering do), so two
  receivers measure up to ~1 ms apart and the DD carries rho_dot_dd x (t_a - t_b) unless the
  user aligns them (core.gnss.dd does, with Doppler). ``measurement_time_offset_s`` shifts a
  receiver's sampling instant further (an extra, unreported offset); ``clock.offset_s = 0``
  with ``drift_sps = 0`` and ``h0 = h_2 = 0`` is a receiver steered to GPS time.

Default noise levels reproduce the paper's Table 4; their derivation is in docs/simulator.md.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from core.constants import C_MPS, LAMBDA_L1_M as _LAMBDA_L1_M
from core.frames import GnssEpoch, ReceiverPosition, SatObservation
from core.geodesy import enu_rotation, geodetic_to_ecef
from core.gnss.signals import PREFERRED_SIGNALS, SYSTEM_LETTERS, sv_key, systems_from_names, wavelength_m
from core.params import ParamError, Variant, check, fill_options, options_field
from core.gnss.spp import klobuchar_delay_m, saastamoinen_delay_m
from drivers.gnss import RECEIVERS, receiver_driver
from sim.constellation import Constellation, SatTrack, gps_time_add
from sim.trajectory import NED_TO_ENU, Trajectory, dcm_bn

TWO_PI = 2.0 * math.pi
# code chip length per system (spreading code rate: GPS/QZSS C/A and Galileo E1 OS 1.023 Mchip/s,
# BeiDou B1I 2.046 Mchip/s; Galileo's BOC(1,1) is modelled as BPSK, a conservative code noise)
CHIP_M = {"G": C_MPS / 1.023e6, "E": C_MPS / 1.023e6, "J": C_MPS / 1.023e6, "C": C_MPS / 2.046e6}
PRN_LIMITS = {"G": 32, "E": 36, "C": 63, "J": 10}


def _system_letter(name: str, key: str) -> str:
    if SYSTEM_LETTERS.get(name) not in PRN_LIMITS:
        raise ParamError(key, "one of gps, galileo, beidou, qzss")
    return SYSTEM_LETTERS[name]


def stream(seed: int, name: str) -> np.random.Generator:
    """An independent random stream per named part, so adding one part never shifts another."""
    return np.random.default_rng(np.random.SeedSequence([seed & 0xFFFFFFFF, zlib.crc32(name.encode())]))


# ---- parameters ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ClockParams:
    offset_s: float | None = None          # at t = 0; absent: drawn uniform +-100 us
    drift_sps: float | None = None         # absent: drawn, sd drift_sd_sps
    drift_sd_sps: float = 1e-7             # TCXO frequency error ~0.1 ppm
    h0: float = 2e-19                      # white frequency noise (Allan h0), s
    h_2: float = 2e-23                     # random-walk frequency noise (Allan h_-2), 1/s
    max_offset_s: float = 0.5e-3           # beyond it the receiver jumps its clock by 1 ms

    def __post_init__(self):
        check(self.offset_s is None or abs(self.offset_s) < 1e-3, "offset_s", "|offset| < 1 ms")
        check(self.drift_sps is None or abs(self.drift_sps) < 1e-5, "drift_sps", "|drift| < 1e-5")
        for k in ("drift_sd_sps", "h0", "h_2"):
            check(getattr(self, k) >= 0.0, k, "a number >= 0")
        check(1e-6 <= self.max_offset_s <= 1e-3, "max_offset_s", "1e-6 .. 1e-3 s")


SIMULATED_RECEIVER_OPTIONS = Variant("type", lambda: RECEIVERS,
                                     lambda name: receiver_driver(name).SimulatedOptions)


@dataclass(frozen=True)
class ReceiverParams:
    """One simulated receiver. ``type`` names its driver (``drivers.gnss.RECEIVERS``), whose
    ``SimulatedReceiver`` puts the observables on the wire (sim/world.py) and whose
    ``SimulatedOptions`` are the type's own keys of the same table (e.g. ``ubx_generation``)."""

    type: str = "ubx"
    clock: ClockParams = field(default_factory=ClockParams)
    measurement_time_offset_s: float = 0.0
    output_latency_s: float = 0.05         # measurement instant -> first byte at the host
    output_jitter_s: float = 0.01
    baudrate: int = 115200
    options: Any = options_field(SIMULATED_RECEIVER_OPTIONS)

    def __post_init__(self):
        fill_options(self)
        check(self.baudrate >= 9600, "baudrate", "a baud rate >= 9600")
        check(abs(self.measurement_time_offset_s) <= 0.1, "measurement_time_offset_s", "|offset| <= 0.1 s")
        check(0.0 <= self.output_latency_s < 0.9, "output_latency_s", "0 .. 0.9 s")
        check(0.0 <= self.output_jitter_s < 0.1, "output_jitter_s", "0 .. 0.1 s")


@dataclass(frozen=True)
class NoiseParams:
    cn0_zenith_dbhz: float = 47.0
    cn0_elevation_db: float = 10.0         # C/N0 += this * log10(sin el)
    cn0_sat_sd_db: float = 1.5
    cn0_jitter_db: float = 0.5
    pll_bandwidth_hz: float = 15.0
    dll_bandwidth_hz: float = 1.0
    integration_s: float = 0.02
    correlator_spacing_chips: float = 0.5
    phase_floor_mm: float = 1.0
    code_floor_m: float = 0.1
    doppler_sd_hz: float = 0.05            # at 45 dB-Hz
    multipath_phase_mm: float = 2.0        # GM sigma at zenith, grows as 1/sin(el)
    multipath_code_m: float = 0.4
    multipath_tau_s: float = 100.0
    multipath_el_exponent: float = 1.0     # multipath sigma ~ sin(el)^-exponent
    iono_scale: float = 1.25               # true ionosphere / broadcast model
    troposphere: bool = True

    def __post_init__(self):
        check(20.0 <= self.cn0_zenith_dbhz <= 60.0, "cn0_zenith_dbhz", "20..60 dB-Hz")
        for k in ("cn0_elevation_db", "cn0_sat_sd_db", "multipath_el_exponent", "cn0_jitter_db", "phase_floor_mm",
                  "code_floor_m", "doppler_sd_hz", "multipath_phase_mm", "multipath_code_m",
                  "iono_scale"):
            check(getattr(self, k) >= 0.0, k, "a number >= 0")
        for k in ("pll_bandwidth_hz", "dll_bandwidth_hz", "integration_s", "multipath_tau_s"):
            check(getattr(self, k) > 0.0, k, "a number > 0")
        check(0.05 <= self.correlator_spacing_chips <= 1.0, "correlator_spacing_chips", "0.05..1 chip")


@dataclass(frozen=True)
class SlipEvent:
    t_s: float
    receiver: Literal["a", "b"]
    prn: int
    cycles: int = 0                        # 0: a random non-zero number of cycles
    flagged: bool = True                   # the receiver reports it (lock time restarts)
    system: str = "gps"                    # the system of prn

    def __post_init__(self):
        letter = _system_letter(self.system, "system")
        check(1 <= self.prn <= PRN_LIMITS[letter], "prn", f"a {self.system} PRN 1..{PRN_LIMITS[letter]}")

    @property
    def sv(self) -> str:
        return sv_key(SYSTEM_LETTERS[self.system], self.prn)


@dataclass(frozen=True)
class SignalLoss:
    t_start_s: float
    t_end_s: float
    prns: tuple[int, ...] = ()             # empty: every satellite (a full outage)
    receivers: Literal["a", "b", "ab"] = "ab"
    system: str = "gps"                    # the system of prns

    def __post_init__(self):
        check(self.t_end_s > self.t_start_s, "t_end_s", "a time after t_start_s")
        letter = _system_letter(self.system, "system")
        check(all(1 <= p <= PRN_LIMITS[letter] for p in self.prns), "prns",
              f"{self.system} PRNs 1..{PRN_LIMITS[letter]}")

    @property
    def svs(self) -> frozenset[str]:
        return frozenset(sv_key(SYSTEM_LETTERS[self.system], p) for p in self.prns)


@dataclass(frozen=True)
class GnssParams:
    baseline_m: float = 0.20
    master_offset_m: tuple[float, float, float] | None = None   # absent: (-baseline/2, 0, 0)
    rate_hz: float = 1.0
    ambiguity_offset_max_cyc: int = 20
    half_cycle_probability: float = 0.0
    half_cycle_resolve_s: float = 12.0
    random_slips_per_hour: float = 0.0
    acquisition_s: float = 3.0             # visible this long before tracking starts
    noise: NoiseParams = field(default_factory=NoiseParams)
    a: ReceiverParams = field(default_factory=ReceiverParams)
    b: ReceiverParams = field(default_factory=ReceiverParams)
    slips: tuple[SlipEvent, ...] = ()
    losses: tuple[SignalLoss, ...] = ()
    outages: tuple[SignalLoss, ...] = ()   # prns must be empty: everything lost
    position_sd_m: float = 1.5             # the receivers' own position solution (NAV-PVT/PBN)
    # u-blox: also send, right at the start, the subframes 1-3 the receivers decoded during the
    # 30 s frame before it (as if the daemon had been listening already), so ephemerides are
    # complete at once instead of after up to 48 s. Ashtech receivers send SNV anyway.
    ephemeris_at_start: bool = True
    systems: tuple[str, ...] = ("gps",)    # the systems flown: any of gps, galileo, beidou, qzss

    def __post_init__(self):
        try:
            systems_from_names(list(self.systems))
        except ValueError as e:
            raise ParamError("systems", str(e)) from None
        check(0.05 <= self.baseline_m <= 10.0, "baseline_m", "0.05..10 m")
        check(self.master_offset_m is None or len(self.master_offset_m) == 3, "master_offset_m",
              "three numbers (body axes, m)")
        check(self.rate_hz in (1.0, 2.0, 5.0, 10.0), "rate_hz", "1, 2, 5 or 10 Hz")
        check(self.ambiguity_offset_max_cyc >= 0, "ambiguity_offset_max_cyc", "an integer >= 0")
        check(0.0 <= self.half_cycle_probability <= 1.0, "half_cycle_probability", "0..1")
        check(self.half_cycle_resolve_s >= 0.0, "half_cycle_resolve_s", "a number >= 0")
        check(self.random_slips_per_hour >= 0.0, "random_slips_per_hour", "a number >= 0")
        check(self.acquisition_s >= 0.0, "acquisition_s", "a number >= 0")
        check(all(not o.prns for o in self.outages), "outages", "outages without prns (all are lost)")
        check(self.position_sd_m >= 0.0, "position_sd_m", "a number >= 0")

    @property
    def system_letters(self) -> tuple[str, ...]:
        return systems_from_names(list(self.systems))


# ---- per-receiver state --------------------------------------------------------------------

@dataclass
class _Lock:
    start_s: float                 # true time the carrier lock began
    n_cyc: int
    half_cyc: float = 0.0          # 0.5 while an unresolved half cycle is in the phase
    half_until_s: float = -math.inf
    sub_half: bool = False         # the receiver has subtracted a half cycle (u-blox subHalfCyc)


class _Clock:
    """Two-state receiver clock (offset s, drift s/s) with 1 ms steering jumps."""

    def __init__(self, p: ClockParams, rng: np.random.Generator):
        self.p = p
        self.rng = rng
        self.offset = p.offset_s if p.offset_s is not None else rng.uniform(-1e-4, 1e-4)
        self.drift = p.drift_sps if p.drift_sps is not None else rng.standard_normal() * p.drift_sd_sps
        self.t = 0.0                           # the offset above holds at true time 0
        self.started = False

    def advance(self, t_s: float) -> bool:
        """Move to time t_s; True if the receiver applied a 1 ms clock jump."""
        if not self.started:                   # the first instant may precede t = 0: extrapolate
            self.offset += self.drift * (t_s - self.t)
            self.t = t_s
            self.started = True
        dt = t_s - self.t
        if dt > 0.0:
            q1 = self.p.h0 / 2.0                      # white FM -> phase random walk
            q2 = 2.0 * math.pi ** 2 * self.p.h_2      # random-walk FM
            w1 = self.rng.standard_normal() * math.sqrt(q1 * dt + q2 * dt ** 3 / 3.0)
            w2 = self.rng.standard_normal() * math.sqrt(q2 * dt)
            self.offset += self.drift * dt + w1
            self.drift += w2
            self.t = t_s
        if abs(self.offset) > self.p.max_offset_s:
            self.offset -= math.copysign(1e-3, self.offset)
            return True
        return False


@dataclass
class EpochTruth:
    """What the truth file records per GNSS epoch (see sim/truth.py)."""

    index: int
    t_s: float                          # scenario time of receiver a's sampling instant
    week: int
    tow_s: float                        # receiver time tag of the epoch
    baseline_enu_m: np.ndarray
    euler_rad: np.ndarray               # (roll, pitch, yaw) at t_s
    refs: dict[str, str]                # system -> reference sv (highest common satellite)
    dd_cycles: dict[str, int]           # sv -> N_dd = (N_a^i - N_b^i) - (N_a^ref - N_b^ref), ref of its system
    half_dd: dict[str, float]           # unresolved half cycles in the DD (nonzero entries only)
    outage: dict[str, bool]             # per receiver: no satellite reported
    n_sats: dict[str, int]
    clock_s: dict[str, float]           # receiver clock offsets
    slips: dict[str, list[str]]         # satellites with a slip at this epoch


@dataclass
class EpochOutput:
    truth: EpochTruth
    epochs: dict[str, GnssEpoch]        # t_rx_ns = 0; the world stamps it
    positions: dict[str, ReceiverPosition]
    t_out_s: dict[str, float]           # scenario time the receiver starts sending this epoch
    half_sub: dict[str, dict[str, bool]]  # u-blox subHalfCyc per receiver and satellite
    el_az_deg: dict[str, dict[str, tuple[float, float]]]   # tracked satellites' elevation, azimuth


class GnssSimulator:
    """Generates the epochs of both receivers in order (see the module docstring)."""

    def __init__(self, p: GnssParams, constellation: Constellation, trajectory: Trajectory,
                 site_llh: tuple[float, float, float], start_week: int, start_tow_s: float,
                 seed: int, duration_s: float, resets=()):
        self.p = p
        # receiver resets (sim/faults.py receiver_reset): (receiver, t_start_s, t_end_s, half_unresolved_s)
        self.resets = tuple(resets)
        self.in_reset = {"a": False, "b": False}
        self.con = constellation
        self.traj = trajectory
        self.lat, self.lon, self.h = site_llh
        self.site_ecef = geodetic_to_ecef(self.lat, self.lon, self.h)
        self.r_enu = enu_rotation(self.lat, self.lon)            # ECEF -> ENU
        self.week0, self.tow0 = start_week, start_tow_s
        self.duration_s = duration_s
        self.seed = seed
        off = p.master_offset_m if p.master_offset_m is not None else (-p.baseline_m / 2.0, 0.0, 0.0)
        self.lever = {"a": np.asarray(off, float),
                      "b": np.asarray(off, float) + np.array([p.baseline_m, 0.0, 0.0])}
        self.rx = {"a": p.a, "b": p.b}
        self.clock = {r: _Clock(self.rx[r].clock, stream(seed, f"clock.{r}")) for r in "ab"}
        # Random streams per system (GPS keeps the names it always had), so flying more systems
        # leaves the GPS observables of a scenario as they are.
        letters = p.system_letters

        def streams_of(name):
            return {q: stream(seed, name if q == "G" else f"{name}.{q}") for q in letters}

        self.noise_rng = {r: streams_of(f"noise.{r}") for r in "ab"}
        self.mp_rng = streams_of("multipath")
        self.lock_rng = streams_of("locks")
        self.event_rng = streams_of("events")
        self.out_rng = stream(seed, "output")
        svs = [q for q in self.con.svs() if q[0] in p.system_letters]
        self.svs = svs
        cn0_rng = streams_of("cn0")
        self.cn0_offset = {sv: cn0_rng[sv[0]].standard_normal() * p.noise.cn0_sat_sd_db for sv in svs}
        # multipath GM states (unit variance) per antenna and satellite: [phase, code]
        self.mp = {(r, sv): self.mp_rng[sv[0]].standard_normal(2) for r in "ab" for sv in svs}
        self.locks: dict[str, dict[str, _Lock]] = {"a": {}, "b": {}}
        self.visible_since: dict[str, dict[str, float]] = {"a": {}, "b": {}}
        self.pos_err = {r: np.zeros(3) for r in "ab"}
        self.pos_rng = stream(seed, "position")
        self.t_prev = {"a": -math.inf, "b": -math.inf}
        self.first = True

    # ---- geometry ----
    def antenna_state(self, receiver: str, t_s: float):
        """ECEF position and velocity of a receiver's antenna at scenario time t_s."""
        st = self.traj.state(np.array([t_s]))
        c_bn = dcm_bn(st.euler_rad)[0]
        lever = self.lever[receiver]
        d_ned = c_bn @ lever
        v_ned = c_bn @ np.cross(st.omega_nb_b_rps[0], lever)
        to_ecef = self.r_enu.T @ NED_TO_ENU
        return self.site_ecef + to_ecef @ d_ned, to_ecef @ v_ned, st.euler_rad[0]

    def baseline_enu(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        st = self.traj.state(np.array([t_s]))
        c_bn = dcm_bn(st.euler_rad)[0]
        return NED_TO_ENU @ (c_bn @ np.array([self.p.baseline_m, 0.0, 0.0])), st.euler_rad[0]

    # ---- events ----
    def _lost(self, receiver: str, sv: str, t_s: float) -> bool:
        for ev in self.p.losses + self.p.outages:
            if receiver in ev.receivers and ev.t_start_s <= t_s < ev.t_end_s and (not ev.prns or sv in ev.svs):
                return True
        return False

    def _outage(self, receiver: str, t_s: float) -> bool:
        return any(receiver in ev.receivers and ev.t_start_s <= t_s < ev.t_end_s for ev in self.p.outages)

    def _new_lock(self, t_s: float, pr_m: float, phase_wo_n_cyc: float, warm: bool, lam_m: float,
                  system: str = "G") -> _Lock:
        p = self.p
        rng = self.lock_rng[system]
        k = int(rng.integers(-p.ambiguity_offset_max_cyc, p.ambiguity_offset_max_cyc + 1))
        n = int(round(pr_m / lam_m - phase_wo_n_cyc)) + k
        lock = _Lock(t_s - (rng.uniform(100.0, 1000.0) if warm else 0.0), n)
        if not warm and p.half_cycle_probability > 0.0:
            if rng.random() < p.half_cycle_probability:
                lock.half_cyc = 0.5
            lock.half_until_s = t_s + p.half_cycle_resolve_s
        return lock

    # ---- one epoch ----
    def epoch(self, k: int) -> EpochOutput:
        p, nz = self.p, self.p.noise
        t_tag = k / p.rate_hz
        week, tow = gps_time_add(self.week0, self.tow0, t_tag)
        truth_epochs: dict[str, GnssEpoch] = {}
        positions: dict[str, ReceiverPosition] = {}
        t_out: dict[str, float] = {}
        half_sub: dict[str, dict[str, bool]] = {}
        el_az: dict[str, dict[str, tuple[float, float]]] = {}
        clocks: dict[str, float] = {}
        slipped: dict[str, list[str]] = {"a": [], "b": []}
        t_true: dict[str, float] = {}
        geo_cache = {}
        for r in "ab":
            rp = self.rx[r]
            clk = self.clock[r]
            # true instant at which the receiver clock reads the tag: t = T - dt(t) - offset
            t_r = t_tag - rp.measurement_time_offset_s
            t_r -= clk.offset + clk.drift * (t_r - clk.t)
            reset = clk.advance(t_r)
            if reset:
                t_r = t_tag - rp.measurement_time_offset_s - clk.offset
            t_true[r] = t_r
            clocks[r] = clk.offset
            x_ant, v_ant, _ = self.antenna_state(r, t_r)
            w_r, tow_r = gps_time_add(self.week0, self.tow0, t_r)
            outage = self._outage(r, t_r)
            # a reset: nothing tracked in its interval; at the first epoch after it every visible
            # satellite again at once, with new locks whose half cycle is unresolved for a while
            resetting = next((ev for ev in self.resets if ev[0] == r and ev[1] <= t_r < ev[2]), None)
            reacquire = next((ev for ev in self.resets if ev[0] == r and ev[2] <= t_r), None) \
                if self.in_reset[r] and resetting is None else None
            self.in_reset[r] = resetting is not None
            outage = outage or resetting is not None
            sats: list[SatObservation] = []
            subs: dict[str, bool] = {}
            geo_deg: dict[str, tuple[float, float]] = {}
            rngs = self.noise_rng[r]
            dt_epoch = t_r - self.t_prev[r] if math.isfinite(self.t_prev[r]) else 1.0 / p.rate_hz
            for sv in self.svs:
                eph = self.con.ephemeris(sv, w_r, tow_r)
                if eph is None:
                    continue
                signal = PREFERRED_SIGNALS[eph.system][0]
                lam = wavelength_m(eph.system, signal)
                rng, mp_rng, event_rng = rngs[eph.system], self.mp_rng[eph.system], self.event_rng[eph.system]
                key = (sv, k)
                if key not in geo_cache:
                    geo_cache[key] = SatTrack(eph, w_r, tow_r - 0.075)
                track = geo_cache[key]
                g = track.signal(tow_r, x_ant, v_ant)
                enu = self.r_enu @ g.los_ecef
                el = math.asin(max(-1.0, min(1.0, enu[2])))
                az = math.atan2(enu[0], enu[1]) % TWO_PI
                # multipath GM step (phase, code), kept running for every satellite
                phi = math.exp(-dt_epoch / nz.multipath_tau_s)
                self.mp[(r, sv)] = phi * self.mp[(r, sv)] + math.sqrt(1.0 - phi * phi) * mp_rng.standard_normal(2)
                vis = self.con.visible(az, el) and not outage and not self._lost(r, sv, t_r)
                locks, since = self.locks[r], self.visible_since[r]
                if not vis:
                    locks.pop(sv, None)
                    since.pop(sv, None)
                    continue
                since.setdefault(sv, -math.inf if self.first or reacquire is not None else t_r)
                if t_r - since[sv] < p.acquisition_s:
                    continue
                s_el = max(math.sin(el), 0.05)
                # atmosphere and clocks
                iono = nz.iono_scale * klobuchar_delay_m(self.con.iono, self.lat, self.lon, az, el, tow_r) \
                    if self.con.iono is not None else 0.0
                if lam != _LAMBDA_L1_M:                  # the delay scales with 1/f^2 (B1I)
                    iono *= (lam / _LAMBDA_L1_M) ** 2
                trop = saastamoinen_delay_m(self.lat, self.h, el) if nz.troposphere else 0.0
                clk_m = C_MPS * (clk.offset - g.sat_clock_s)
                cn0 = (nz.cn0_zenith_dbhz + nz.cn0_elevation_db * math.log10(s_el) + self.cn0_offset[sv]
                       + rng.standard_normal() * nz.cn0_jitter_db)
                cn0_lin = 10.0 ** (cn0 / 10.0)
                T, d = nz.integration_s, nz.correlator_spacing_chips
                sd_phase_cyc = math.hypot(
                    math.sqrt(nz.pll_bandwidth_hz / cn0_lin * (1.0 + 1.0 / (2.0 * T * cn0_lin))) / TWO_PI,
                    nz.phase_floor_mm * 1e-3 / lam)
                sd_code_m = math.hypot(
                    CHIP_M[eph.system] * math.sqrt(nz.dll_bandwidth_hz * d / (2.0 * cn0_lin) * (1.0 + 2.0 / (T * cn0_lin * (2.0 - d)))),
                    nz.code_floor_m)
                sd_dopp_hz = nz.doppler_sd_hz * 10.0 ** ((45.0 - cn0) / 20.0)
                mp_ph, mp_cd = self.mp[(r, sv)]
                mp_scale = s_el ** -nz.multipath_el_exponent
                pr = (g.range_m + clk_m + iono + trop + mp_cd * nz.multipath_code_m * mp_scale
                      + rng.standard_normal() * sd_code_m)
                phase_wo_n = (g.range_m + clk_m - iono + trop + mp_ph * nz.multipath_phase_mm * 1e-3 * mp_scale) \
                    / lam + rng.standard_normal() * sd_phase_cyc
                dopp = -(g.range_rate_mps + C_MPS * (clk.drift - g.sat_clock_rate_sps)) / lam \
                    + rng.standard_normal() * sd_dopp_hz
                lock = locks.get(sv)
                slip = False
                if lock is None:
                    lock = locks[sv] = self._new_lock(t_r, pr, phase_wo_n, self.first, lam, eph.system)
                    slip = not self.first
                    if reacquire is not None:
                        lock.half_until_s = max(lock.half_until_s, t_r + reacquire[3])
                else:
                    for ev in p.slips:
                        if ev.receiver == r and ev.sv == sv and self.t_prev[r] < ev.t_s <= t_r:
                            cyc = ev.cycles or int(event_rng.choice([-3, -2, -1, 1, 2, 3]))
                            lock.n_cyc += cyc
                            slipped[r].append(sv)
                            if ev.flagged:
                                lock.start_s = t_r
                                slip = True
                    if p.random_slips_per_hour > 0.0 and \
                            event_rng.random() < p.random_slips_per_hour * dt_epoch / 3600.0:
                        lock.n_cyc += int(event_rng.choice([-2, -1, 1, 2]))
                        lock.start_s = t_r
                        slipped[r].append(sv)
                        slip = True
                if lock.half_cyc and t_r >= lock.half_until_s:
                    lock.half_cyc = 0.0                  # resolved: the receiver subtracts it
                    lock.sub_half = True
                half_resolved = t_r >= lock.half_until_s
                subs[sv] = lock.sub_half
                sats.append(SatObservation(
                    prn=eph.prn, system=eph.system, signal=signal, pseudorange_m=float(pr), carrier_phase_cyc=float(phase_wo_n + lock.n_cyc + lock.half_cyc),
                    doppler_hz=float(dopp), cn0_dbhz=float(cn0), lock_time_s=float(t_r - lock.start_s),
                    half_cycle_resolved=half_resolved, slip=slip, pr_std_m=sd_code_m,
                    cp_std_cyc=sd_phase_cyc, doppler_std_hz=sd_dopp_hz))
                geo_cache[(sv, k, r)] = (el, lock)
                geo_deg[sv] = (math.degrees(el), math.degrees(az))
            truth_epochs[r] = GnssEpoch(receiver_id=r, gps_week=week, tow_s=tow, t_rx_ns=0,
                                        sats=tuple(sats), clock_reset=reset)
            half_sub[r] = subs
            el_az[r] = geo_deg
            # the receiver's own position fix: slowly wandering error around the antenna
            a = math.exp(-dt_epoch / 60.0)
            self.pos_err[r] = a * self.pos_err[r] + math.sqrt(1 - a * a) * self.pos_rng.standard_normal(3) \
                * p.position_sd_m * np.array([1.0, 1.0, 1.0])
            positions[r] = ReceiverPosition(r, tow, tuple(float(x) for x in x_ant + self.pos_err[r]),
                                            clock_bias_m=C_MPS * clk.offset)
            t_out[r] = t_r + rp.output_latency_s + self.out_rng.uniform(0.0, rp.output_jitter_s)
            self.t_prev[r] = t_r
        self.first = False
        truth = self._truth(k, week, tow, t_true["a"], truth_epochs, geo_cache, clocks, slipped)
        return EpochOutput(truth, truth_epochs, positions, t_out, half_sub, el_az)

    def _truth(self, k, week, tow, t_a, epochs, cache, clocks, slipped) -> EpochTruth:
        base, euler = self.baseline_enu(t_a)
        common = sorted(set(s.sv for s in epochs["a"].sats) & set(s.sv for s in epochs["b"].sats))
        refs, dd, half = {}, {}, {}
        for system in sorted({q[0] for q in common}):
            members = [q for q in common if q[0] == system]
            ref = refs[system] = max(members, key=lambda q: cache[(q, k, "a")][0])
            la, lb = cache[(ref, k, "a")][1], cache[(ref, k, "b")][1]
            n_ref, h_ref = la.n_cyc - lb.n_cyc, la.half_cyc - lb.half_cyc
            for q in members:
                if q == ref:
                    continue
                ia, ib = cache[(q, k, "a")][1], cache[(q, k, "b")][1]
                dd[q] = (ia.n_cyc - ib.n_cyc) - n_ref
                h = (ia.half_cyc - ib.half_cyc) - h_ref
                if h:
                    half[q] = h
        return EpochTruth(k, t_a, week, tow, base, euler, refs, dd, half,
                          {r: not epochs[r].sats for r in "ab"}, {r: len(epochs[r].sats) for r in "ab"},
                          clocks, slipped)

    def run(self):
        n = int(math.floor(self.duration_s * self.p.rate_hz + 1e-9)) + 1
        for k in range(n):
            yield self.epoch(k)
