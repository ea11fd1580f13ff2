"""GNSS systems and their signals: the one table of carrier frequencies and wavelengths.

A satellite is named by its RINEX 3 system letter and its number within the system
(:attr:`core.frames.SatObservation.sv`, e.g. ``"E11"``); a signal by its RINEX 3 band and
attribute (``"1C"``). The systems (DESIGN.md "Conventions"; facts and sources in
../shared/reference/multi-gnss.md sections 1.2, 5 and 6):

=========  ======  ==========================================================  ============
system     letter  signals the compass reads (preference order)                carrier, MHz
=========  ======  ==========================================================  ============
GPS        G       1C (L1 C/A)                                                 1575.42
Galileo    E       1C (E1 pilot), 1X (E1 B+C), 1B (E1 data)                    1575.42
BeiDou     C       2I (B1I, D1/D2), 1P, 1D, 1X (B1C pilot, data, both)         1561.098 / 1575.42
QZSS       J       1C (L1 C/A)                                                 1575.42
GLONASS    R       1C (L1OF, FDMA)                                             1602 + 0.5625 k
=========  ======  ==========================================================  ============

BeiDou B1I is band 2 in RINEX 3.01 and 3.03+ and band 1 (``1I``) in RINEX 3.02 only; readers
turn ``1I`` into ``2I`` (:func:`canonical_signal`), so the core sees one spelling. Band 1 of
BeiDou from 3.03 on is B1C/B1A on 1575.42 MHz. QZSS numbers are the RINEX ones (``J01`` = PRN
193). GLONASS is read and counted but never enters the double differences: with a wavelength
per satellite the DD ambiguity is not an integer without inter-frequency bias handling
(docs/gnss-core.md).

Names used in configuration files: ``gps``, ``galileo``, ``beidou``, ``qzss`` (the systems the
double differences may use, :data:`FIXABLE_SYSTEMS`) and ``glonass``.
"""

from __future__ import annotations

from core.constants import C_MPS, F_L1_HZ

__all__ = ["SYSTEM_LETTERS", "SYSTEM_NAMES", "FIXABLE_SYSTEMS", "PREFERRED_SIGNALS", "carrier_hz",
           "wavelength_m", "canonical_signal", "systems_from_names", "sv_key", "is_beidou_geo"]

# configuration name -> RINEX 3 letter
SYSTEM_LETTERS = {"gps": "G", "galileo": "E", "beidou": "C", "qzss": "J", "glonass": "R"}
SYSTEM_NAMES = {v: k for k, v in SYSTEM_LETTERS.items()}
FIXABLE_SYSTEMS = ("G", "E", "C", "J")          # CDMA systems whose DD ambiguities are integers

# The L1-band signals a receiver's observation of a satellite is taken from, best first. A
# driver that sees several of them for one satellite keeps the first listed.
PREFERRED_SIGNALS = {
    "G": ("1C",),
    "E": ("1C", "1X", "1B"),
    "C": ("2I", "1P", "1D", "1X"),
    "J": ("1C",),
    "R": ("1C",),
}

F_B1I_HZ = 1_561.098e6                          # BeiDou B1I (BDS-SIS-ICD-B1I-3.0)
F_G1_HZ = 1_602.0e6                             # GLONASS L1OF channel 0 (ICD GLONASS 5.1)
DF_G1_HZ = 0.5625e6                             # GLONASS L1OF channel spacing
F_G2_HZ, DF_G2_HZ = 1_246.0e6, 0.4375e6

# (system, band) -> carrier, Hz, for the CDMA systems (RINEX 3.04 section 5.1 Table 1)
_CARRIER_HZ = {
    ("G", "1"): F_L1_HZ, ("G", "2"): 1_227.60e6, ("G", "5"): 1_176.45e6,
    ("E", "1"): F_L1_HZ, ("E", "5"): 1_176.45e6, ("E", "7"): 1_207.14e6, ("E", "8"): 1_191.795e6,
    ("E", "6"): 1_278.75e6,
    ("C", "2"): F_B1I_HZ, ("C", "1"): F_L1_HZ, ("C", "7"): 1_207.14e6, ("C", "6"): 1_268.52e6,
    ("C", "5"): 1_176.45e6, ("C", "8"): 1_191.795e6,
    ("J", "1"): F_L1_HZ, ("J", "2"): 1_227.60e6, ("J", "5"): 1_176.45e6, ("J", "6"): 1_278.75e6,
}
# L1 C/A wavelength computed once, exactly as core.constants.LAMBDA_L1_M (same float)
_WAVELENGTH_M = {k: C_MPS / f for k, f in _CARRIER_HZ.items()}


def canonical_signal(system: str, signal: str) -> str:
    """The signal code the core uses: BeiDou ``1I``/``1Q`` (the RINEX 3.02 spelling of B1I, which
    some writers keep in other versions; band 1 of BeiDou has no I/Q attribute from 3.03 on) is
    ``2I``/``2Q``; every other code is returned unchanged."""
    if system == "C" and signal in ("1I", "1Q"):
        return "2" + signal[1:]
    return signal


def carrier_hz(system: str, signal: str, glonass_k: int | None = None) -> float:
    """Carrier frequency (Hz) of a signal; GLONASS FDMA bands need the channel ``glonass_k``."""
    band = signal[:1]
    if system == "R" and band in ("1", "2"):
        if glonass_k is None or not -7 <= glonass_k <= 6:
            raise ValueError(f"GLONASS {signal}: frequency channel {glonass_k!r} (expected -7..6)")
        return F_G1_HZ + DF_G1_HZ * glonass_k if band == "1" else F_G2_HZ + DF_G2_HZ * glonass_k
    try:
        return _CARRIER_HZ[(system, band)]
    except KeyError:
        raise ValueError(f"no carrier known for system {system!r} signal {signal!r}") from None


def wavelength_m(system: str, signal: str, glonass_k: int | None = None) -> float:
    """Carrier wavelength (m) of a signal: c / f (GPS L1 C/A ~0.190294 m, BeiDou B1I ~0.192039 m)."""
    if system != "R":
        w = _WAVELENGTH_M.get((system, signal[:1]))
        if w is not None:
            return w
    return C_MPS / carrier_hz(system, signal, glonass_k)


def systems_from_names(names) -> tuple[str, ...]:
    """Configuration names (``["gps", "galileo", ...]``, any order, no repeats) -> RINEX letters in
    the order of :data:`FIXABLE_SYSTEMS`; ValueError naming what was wrong."""
    if isinstance(names, str) or not isinstance(names, (list, tuple)) or not names:
        raise ValueError(f"a non-empty list of {', '.join(SYSTEM_NAMES[s] for s in FIXABLE_SYSTEMS)}")
    bad = [n for n in names if not isinstance(n, str) or SYSTEM_LETTERS.get(n) not in FIXABLE_SYSTEMS]
    if bad:
        raise ValueError(f"systems among {', '.join(SYSTEM_NAMES[s] for s in FIXABLE_SYSTEMS)}, "
                         f"got {bad[0]!r}")
    if len(set(names)) != len(names):
        raise ValueError("each system once")
    letters = {SYSTEM_LETTERS[n] for n in names}
    return tuple(s for s in FIXABLE_SYSTEMS if s in letters)


def sv_key(system: str, prn: int) -> str:
    """The satellite name used as a key everywhere: system letter + two-digit number ("G05")."""
    return f"{system}{prn:02d}"


def is_beidou_geo(system: str, prn: int) -> bool:
    """BeiDou geostationary satellites (PRN 1-5 and 59-63) broadcast D2 and need the GEO
    orbit rotation (BDS-SIS-ICD-B1I-3.0 5.2.4.12; multi-gnss.md section 3)."""
    return system == "C" and (prn <= 5 or prn >= 59)
