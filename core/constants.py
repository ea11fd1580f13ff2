"""Physical constants, GPS L1 C/A signal parameters (IS-GPS-200, WGS 84) and the orbit constants
of Galileo and BeiDou (carriers of every system: core.gnss.signals)."""

C_MPS = 299_792_458.0                 # speed of light in vacuum, m/s (IS-GPS-200 20.3.4.3)
F_L1_HZ = 1_575.42e6                  # GPS L1 carrier frequency, Hz
LAMBDA_L1_M = C_MPS / F_L1_HZ         # L1 wavelength, m (~0.190294)

GM_WGS84_M3PS2 = 3.986005e14          # Earth's gravitational constant for GPS, m^3/s^2
OMEGA_E_RPS = 7.2921151467e-5         # WGS 84 Earth rotation rate, rad/s
F_REL_S_PER_SQRT_M = -4.442807633e-10  # relativistic clock constant F, s/sqrt(m)
PI_GPS = 3.1415926535898              # the value of pi the GPS ICD mandates for orbits

A_WGS84_M = 6_378_137.0               # WGS 84 semi-major axis, m
F_WGS84 = 1.0 / 298.257223563         # WGS 84 flattening
E2_WGS84 = F_WGS84 * (2.0 - F_WGS84)  # first eccentricity squared

SECONDS_PER_WEEK = 604_800.0
G0_MPS2 = 9.80665                     # standard gravity, m/s^2

# Galileo (OS SIS ICD v2.0 5.1.1) and BeiDou (CGCS2000, BDS-SIS-ICD-B1I-3.0 5.2.4) orbit constants;
# QZSS uses the GPS ones (IS-QZSS-PNT 5.5). Sources: ../shared/reference/multi-gnss.md section 4.
GM_GAL_M3PS2 = 3.986004418e14
OMEGA_E_GAL_RPS = 7.2921151467e-5
F_REL_GAL_S_PER_SQRT_M = -4.442807309e-10
GM_BDS_M3PS2 = 3.986004418e14
OMEGA_E_BDS_RPS = 7.2921150e-5
F_REL_BDS_S_PER_SQRT_M = -4.442807309e-10
