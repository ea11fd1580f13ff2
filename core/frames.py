"""Typed frames shared by drivers, core and service.

These are the contract between parts (DESIGN.md "Interfaces"). Drivers produce them, the core
consumes them. Units are in the field names; angles are radians inside the core.

Sign conventions (RINEX 3, the same as u-blox RXM-RAWX):

* ``carrier_phase_cyc`` grows with range: phase ~ range / lambda + N (+ clock terms).
* ``doppler_hz`` is positive for an approaching satellite, so d(phase)/dt ~ -doppler.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

NAN = math.nan


@dataclass(frozen=True, slots=True)
class SatObservation:
    """One signal of one satellite at one epoch of one receiver.

    The satellite is ``system`` + ``prn`` (RINEX 3 naming, :attr:`sv`); the signal is the RINEX 3
    band + attribute code (``core.gnss.signals``: G "1C"; E "1C"/"1X"/"1B"; C "2I" for B1I, in
    every RINEX version, or "1P"/"1D"/"1X" for B1C; J "1C"; R "1C"). Its carrier and wavelength
    come from ``core.gnss.signals.wavelength_m(system, signal, glonass_k)``.
    """

    prn: int                               # number within the system: G 1-32, E 1-36, C 1-63,
    #                                        J 1-10 (RINEX J01 = QZSS PRN 193), R slot 1-24
    pseudorange_m: float = NAN
    carrier_phase_cyc: float = NAN         # RINEX sign convention (see module docstring)
    doppler_hz: float = NAN                # positive when approaching
    cn0_dbhz: float = NAN
    lock_time_s: float = NAN               # continuous carrier lock; NaN if unknown
    pr_valid: bool = True
    cp_valid: bool = True
    half_cycle_resolved: bool = True       # False: phase may still carry a half-cycle error
    slip: bool = False                     # receiver-flagged loss of lock since last epoch (RINEX LLI bit 0)
    pr_std_m: float = NAN
    cp_std_cyc: float = NAN
    doppler_std_hz: float = NAN
    system: str = "G"                      # RINEX 3 letter: G GPS, E Galileo, C BeiDou, J QZSS, R GLONASS
    signal: str = "1C"                     # RINEX 3 band + attribute (class docstring)
    glonass_k: int | None = None           # GLONASS frequency channel -7..+6 (RAWX freqId - 7), else None

    @property
    def sv(self) -> str:
        """The satellite's name, the key used everywhere: letter + two digits ("G05", "E11")."""
        return f"{self.system}{self.prn:02d}"


@dataclass(frozen=True, slots=True)
class GnssEpoch:
    """The observations of one receiver at one measurement instant, every system.

    ``sats`` holds at most one observation per satellite (:attr:`SatObservation.sv` unique): the
    driver keeps the first signal of ``core.gnss.signals.PREFERRED_SIGNALS`` it has for it. The
    time tag is GPS time whatever the systems (u-blox rcvTow, RINEX GPS time).
    """

    receiver_id: str                       # "a" (master) or "b" (slave), or a RINEX marker
    gps_week: int                          # full GPS week number (no 1024 roll-over)
    tow_s: float                           # receiver time of week of the measurement, s
    t_rx_ns: int                           # host monotonic time the bytes were read, ns
    sats: tuple[SatObservation, ...] = ()
    clock_reset: bool = False              # receiver applied a clock jump at this epoch

    def sat(self, sv: str) -> SatObservation | None:
        """The observation of satellite ``sv`` ("G05"), or None."""
        for s in self.sats:
            if s.sv == sv:
                return s
        return None

    def count_by_system(self) -> dict[str, int]:
        """Observations per system letter, e.g. {"G": 11, "E": 7}."""
        out: dict[str, int] = {}
        for s in self.sats:
            out[s.system] = out.get(s.system, 0) + 1
        return out


@dataclass(frozen=True, slots=True)
class KeplerEphemeris:
    """Broadcast Keplerian ephemeris of one satellite, SI units, angles in radians.

    One type for GPS and QZSS LNAV (IS-GPS-200, IS-QZSS-PNT), Galileo I/NAV (OS SIS ICD) and
    BeiDou D1/D2 (BDS-SIS-ICD-B1I), and for the CNAV-type messages (BeiDou B-CNAV1) through
    ``a_dot_mps`` / ``delta_n_dot_rps2`` (zero for the legacy messages). Times are GPS time,
    converted by the driver: ``week`` is the full GPS week of toe, ``toe_s`` / ``toc_s`` GPS
    seconds relative to that week (Galileo: GST week + 1024, GST seconds = GPS seconds;
    BeiDou: BDT + 14 s, BDT week + 1356). The orbit code (``core.gnss.orbit``) applies each
    system's own constants and the BeiDou GEO rotation.
    """

    prn: int                               # number within the system (SatObservation.prn)
    week: int                              # full GPS week of toe
    toe_s: float                           # ephemeris reference time, GPS seconds of week
    toc_s: float                           # clock reference time, GPS s relative to ``week``
    iode: int                              # issue of data: GPS/QZSS IODE, Galileo IODnav,
    #                                        BeiDou AODE (D1/D2) or IODE (B-CNAV1)
    iodc: int                              # GPS/QZSS IODC, Galileo IODnav, BeiDou AODC or IODC
    sqrt_a_sqrtm: float                    # sqrt of semi-major axis, sqrt(m) (CNAV: of A at toe)
    e: float                               # eccentricity
    i0_rad: float
    omega0_rad: float                      # longitude of ascending node at weekly epoch
    omega_rad: float                       # argument of perigee
    m0_rad: float
    delta_n_rps: float                     # mean motion difference, rad/s
    idot_rps: float
    omega_dot_rps: float
    cuc_rad: float
    cus_rad: float
    crc_m: float
    crs_m: float
    cic_rad: float
    cis_rad: float
    af0_s: float
    af1_sps: float
    af2_sps2: float
    tgd_s: float                           # group delay the L1-band user subtracts: GPS/QZSS
    #                                        TGD, Galileo BGD(E1,E5b), BeiDou TGD1 (B1I) or
    #                                        TGD_B1Cp (B-CNAV1)
    ura_index: int = 0                     # GPS/QZSS URA index, Galileo SISA index, BeiDou URAI
    health: int = 0                        # as broadcast: GPS/QZSS 6-bit SV health; Galileo in the
    #                                        RINEX packing (bit 0 E1-B DVS, bits 1-2 E1-B HS, 3 E5a
    #                                        DVS, 4-5 E5a HS, 6 E5b DVS, 7-8 E5b HS); BeiDou SatH1
    fit_interval_flag: int = 0             # GPS/QZSS LNAV fit-interval flag (0 elsewhere)
    t_rx_ns: int = 0                       # host monotonic time the last subframe arrived
    system: str = "G"                      # G, E, C or J
    tgd2_s: float = 0.0                    # the second broadcast group delay: Galileo BGD(E1,E5a),
    #                                        BeiDou TGD2 (B2I); 0 where there is none
    a_dot_mps: float = 0.0                 # CNAV-type: rate of the semi-major axis, m/s
    delta_n_dot_rps2: float = 0.0          # CNAV-type: rate of the mean motion difference, rad/s^2

    @property
    def sv(self) -> str:
        return f"{self.system}{self.prn:02d}"


@dataclass(frozen=True, slots=True)
class KlobucharIono:
    """Broadcast ionosphere coefficients (IS-GPS-200 20.3.3.5.2.5), SI units per semicircle power."""

    alpha: tuple[float, float, float, float]
    beta: tuple[float, float, float, float]


@dataclass(frozen=True, slots=True)
class ReceiverPosition:
    """A receiver's own position solution (u-blox NAV-PVT, Ashtech PBN), for checks and status."""

    receiver_id: str
    tow_s: float
    ecef_m: tuple[float, float, float]
    clock_bias_m: float = NAN
    t_rx_ns: int = 0


# ---- IMU samples: fixed-size records for the lock-free rings -------------------------------
# Axes the sensor set-up does not have are NaN ("absent, never zeros"). Flag bits per record.

FLAG_ALARM = 1 << 0        # device error/alarm bit (ADIS16255 EA)
FLAG_SATURATED = 1 << 1    # value at or beyond the device range
FLAG_OVERFLOW = 1 << 2     # device overflow sentinel (HMC5843 -4096)
FLAG_GAP = 1 << 3          # sequence counter jumped before this sample

GYRO_DTYPE = np.dtype([
    ("t_ns", np.int64),            # sample time on the host monotonic clock, ns
    ("seq", np.uint32),            # bridge sequence counter
    ("rate_rps", np.float64, 3),   # body x, y, z angular rate, rad/s (NaN = axis absent)
    ("temp_c", np.float64, 3),
    ("flags", np.uint16),
])

ACC_DTYPE = np.dtype([
    ("t_ns", np.int64),
    ("seq", np.uint32),
    ("accel_mps2", np.float64, 3),  # body specific force, m/s^2 (NaN = axis absent)
    ("flags", np.uint16),
])

MAG_DTYPE = np.dtype([
    ("t_ns", np.int64),
    ("seq", np.uint32),
    ("field_ut", np.float64, 3),    # body magnetic field, microtesla (NaN = absent or overflow)
    ("flags", np.uint16),
])
