"""GNSS satellites for the simulator, from real broadcast ephemerides.

The default navigation file, ``sim/data/mixed_2024_06_24.nav`` (see ``sim/data/SOURCE.txt``),
holds the GPS LNAV, Galileo I/NAV, BeiDou D1/D2 and QZSS LNAV ephemerides a Septentrio receiver
decoded near Nagoya (35.13 N, 136.98 E) on 2024-06-24 around 08:20 GPST; the GPS ones are valid
from about 08:00 to 12:00 GPST, every system's from 08:20 to 10:00 GPST. A scenario picks a site
and a start time inside that window, the systems it flies (``[gnss] systems``, default GPS), or
names another RINEX navigation file. Near the receiver's longitude every GPS satellite in view
has its ephemeris: 10-12 above a 10 deg mask at its own site (35 N), 7-9 at the scenarios'
default 49 N 137 E (docs/simulator.md).

Orbits and clocks come from ``core.gnss.orbit`` (the ICD user algorithm of each system) and the
ephemeris choice from ``core.gnss.orbit.EphemerisStore.select``: the simulator uses exactly the
ephemerides it broadcasts, so the daemon reconstructs the very orbits the observables were made
from.

Visibility: elevation above ``elevation_mask_deg`` and not behind an obstruction. An
obstruction blocks the azimuth sector [az_min_deg, az_max_deg] (clockwise, may wrap through
north) below ``el_max_deg`` -- a wall, a building, the launcher itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.constants import C_MPS, OMEGA_E_RPS, SECONDS_PER_WEEK
from core.frames import KeplerEphemeris, KlobucharIono
from core.gnss.orbit import EphemerisStore, sagnac_rotate, sat_state
from core.params import check
from drivers.gnss.rinex import read_nav

DEFAULT_NAV = Path(__file__).with_name("data") / "mixed_2024_06_24.nav"
DEG = math.pi / 180.0


@dataclass(frozen=True)
class Obstruction:
    az_min_deg: float
    az_max_deg: float
    el_max_deg: float

    def __post_init__(self):
        for k in ("az_min_deg", "az_max_deg"):
            check(0.0 <= getattr(self, k) <= 360.0, k, "an azimuth in 0..360 deg")
        check(0.0 <= self.el_max_deg <= 90.0, "el_max_deg", "an elevation in 0..90 deg")

    def blocks(self, az_rad: float, el_rad: float) -> bool:
        az = math.degrees(az_rad) % 360.0
        lo, hi = self.az_min_deg, self.az_max_deg
        inside = lo <= az <= hi if lo <= hi else (az >= lo or az <= hi)
        return inside and math.degrees(el_rad) < self.el_max_deg


class Constellation:
    """The ephemerides of a navigation file and the visibility rule of a site."""

    def __init__(self, ephemerides: list[KeplerEphemeris], iono: KlobucharIono | None,
                 elevation_mask_deg: float = 10.0, obstructions: tuple[Obstruction, ...] = (),
                 systems: tuple[str, ...] = ("G",)):
        self.systems = tuple(systems)
        self.store = EphemerisStore(keep_per_prn=64)
        self.ephemerides = [e for e in ephemerides if e.system in self.systems]
        for e in self.ephemerides:
            self.store.add(e)
        self.iono = iono
        self.mask_rad = elevation_mask_deg * DEG
        self.obstructions = tuple(obstructions)

    @classmethod
    def from_file(cls, path: str | Path | None = None, **kw) -> "Constellation":
        """Every system of the file unless ``systems`` is given."""
        nav = read_nav(Path(path) if path else DEFAULT_NAV)
        kw.setdefault("systems", ("G", "E", "C", "J"))
        return cls(nav.ephemerides, nav.iono, **kw)

    def svs(self) -> list[str]:
        """The satellites of the flown systems with an ephemeris, sorted ("E04", "G05", ...)."""
        return self.store.svs()

    def ephemeris(self, sv: str, week: int, tow_s: float) -> KeplerEphemeris | None:
        return self.store.select(sv, week, tow_s)

    def visible(self, az_rad: float, el_rad: float) -> bool:
        return el_rad >= self.mask_rad and not any(o.blocks(az_rad, el_rad) for o in self.obstructions)


@dataclass
class SignalGeometry:
    """One satellite seen from one antenna at one true reception time."""

    range_m: float              # geometric range, satellite at transmit time in the receive-time ECEF
    range_rate_mps: float       # its time derivative (incl. the antenna's own motion)
    los_ecef: np.ndarray        # unit vector antenna -> satellite
    sat_clock_s: float          # satellite clock offset at transmit time (L1 band, incl. relativity)
    sat_clock_rate_sps: float


class SatTrack:
    """A satellite's state near one epoch, expanded linearly about a reference transmit time.

    The two antennas, and the two receivers if their sampling instants differ, see the same
    satellite within ~1 ms of each other; one orbit evaluation per satellite and epoch is
    expanded to first order (the satellite's acceleration of ~0.6 m/s^2 over 10 ms gives
    < 0.05 mm), then each antenna's light time is solved on that expansion.
    """

    def __init__(self, eph: KeplerEphemeris, week: int, tow_ref_s: float):
        st = sat_state(eph, week, tow_ref_s)
        self.eph = eph
        self.tow_ref_s = tow_ref_s
        self.pos = st.pos_m
        self.vel = st.vel_mps
        self.clk = st.clock_s
        self.clk_rate = st.clock_rate_sps

    def signal(self, tow_rx_s: float, ant_ecef_m: np.ndarray, ant_vel_ecef_mps: np.ndarray) -> SignalGeometry:
        tau = 0.075
        for _ in range(4):
            dt = tow_rx_s - tau - self.tow_ref_s
            p = sagnac_rotate(self.pos + self.vel * dt, tau)
            d = p - ant_ecef_m
            rho = math.sqrt(d @ d)
            if abs(rho / C_MPS - tau) < 1e-13:
                break
            tau = rho / C_MPS
        e = d / rho
        # d/dt of R(tau) s(t - tau): R v (1 - tau') + (dR/dtau) s tau', tau' = rho'/c
        v_rot = sagnac_rotate(self.vel, tau)
        rdot0 = float(e @ (v_rot - ant_vel_ecef_mps))
        taudot = rdot0 / C_MPS
        # dR/dtau p = Omega (p_y, -p_x, 0) for R = rotation by -Omega tau about z (as sagnac_rotate)
        dr = OMEGA_E_RPS * np.array([p[1], -p[0], 0.0])
        rdot = float(e @ (v_rot * (1.0 - taudot) + dr * taudot - ant_vel_ecef_mps))
        dt = tow_rx_s - tau - self.tow_ref_s
        return SignalGeometry(rho, rdot, e, self.clk + self.clk_rate * dt, self.clk_rate)


def gps_time_add(week: int, tow_s: float, dt_s: float) -> tuple[int, float]:
    """(week, tow) + dt with the tow kept in [0, 604800)."""
    t = tow_s + dt_s
    shift = math.floor(t / SECONDS_PER_WEEK)
    return week + int(shift), t - shift * SECONDS_PER_WEEK
