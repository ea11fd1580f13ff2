"""The UBX messages this driver uses, as data: identities, payload layouts, length rules.

In the manner of pyubx2's ``ubxtypes_*`` modules: the protocol knowledge is tables, and the
code that reads or writes a payload walks them. Identities are pyubx2's names
(``ubxtypes_core.UBX_MSGIDS``); a test checks every class/id and every layout here against
pyubx2's own tables, field by field (name, offset, size).

Who reads and writes each payload (measured on the real F9 log, 536 RXM-RAWX with about 70
signals each, 2328 RXM-SFRBX, 536 NAV-PVT; docs/gnss-drivers.md "pyubx2"):

============  ==================  ==================  =========================================
message       parse               generate            why
============  ==================  ==================  =========================================
RXM-RAWX      struct (``RAWX_*``)  struct             pyubx2 parses 28x slower (3.6 ms per
                                                      message against 0.13 ms) and builds one
                                                      from keywords in ~3 ms (12 signals)
NAV-PVT       struct (``NAV_PVT``) struct             pyubx2 1.4.0 rounds the scaled lat/lon
                                                      (not the wire value x 1e-7 in 104 / 234
                                                      of 536 frames) and its serialize of them
                                                      does not give the wire bytes back
AID-EPH       pyubx2              struct (``AID_EPH``) pyubx2 1.4.0 builds neither the 104-byte
                                                      form nor the one-SV poll from keywords
RXM-SFRBX     pyubx2              pyubx2
ACK-ACK/NAK   pyubx2              pyubx2
CFG-VALSET    --                  pyubx2 (configdb)
CFG-RATE      --                  pyubx2
CFG-MSG       --                  struct              the 3-byte form (rate on the current
                                                      port) is not reachable from keywords
============  ==================  ==================  =========================================

A layout is a tuple of ``(field of our record, type, ICD name)`` in wire order; the types are
pyubx2's (``U1`` ``I1`` ``X1`` ``U2`` ... ``R8``) plus ``S<n>`` for n raw bytes kept as
``bytes``. :func:`struct_of` turns one into a little-endian ``struct.Struct``.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# ---- identities ------------------------------------------------------------------------------

CLS_NAV, CLS_RXM, CLS_ACK, CLS_CFG, CLS_MON, CLS_AID = 0x01, 0x02, 0x05, 0x06, 0x0A, 0x0B
ID_NAV_PVT, ID_RXM_RAWX, ID_RXM_SFRBX, ID_AID_EPH = 0x07, 0x15, 0x13, 0x31
ID_ACK_NAK, ID_ACK_ACK = 0x00, 0x01
ID_CFG_MSG, ID_CFG_RATE, ID_CFG_VALSET = 0x01, 0x08, 0x8A

# pyubx2 identity -> (class, id) of every message the driver reads or writes
MSGIDS: dict[str, tuple[int, int]] = {
    "NAV-PVT": (CLS_NAV, ID_NAV_PVT),
    "RXM-RAWX": (CLS_RXM, ID_RXM_RAWX),
    "RXM-SFRBX": (CLS_RXM, ID_RXM_SFRBX),
    "ACK-NAK": (CLS_ACK, ID_ACK_NAK),
    "ACK-ACK": (CLS_ACK, ID_ACK_ACK),
    "CFG-MSG": (CLS_CFG, ID_CFG_MSG),
    "CFG-RATE": (CLS_CFG, ID_CFG_RATE),
    "CFG-VALSET": (CLS_CFG, ID_CFG_VALSET),
    "AID-EPH": (CLS_AID, ID_AID_EPH),
}

# Classes of the u-blox 6..9 protocols (NAV RXM INF ACK CFG UPD MON AID TIM ESF MGA LOG SEC HNR
# NAV2); a sync pair followed by any other class byte is not a frame.
UBX_CLASSES = frozenset((0x01, 0x02, 0x04, 0x05, 0x06, 0x09, 0x0A, 0x0B, 0x0D, 0x10, 0x13, 0x21,
                         0x27, 0x28, 0x29))

# ---- field values --------------------------------------------------------------------------------

GNSS_GPS = 0                        # gnssId
SIG_GPS_L1CA = 0                    # sigId of GPS L1 C/A
GNSS_SBAS, GNSS_GALILEO, GNSS_BEIDOU, GNSS_QZSS, GNSS_GLONASS = 1, 2, 3, 5, 6

# The L1-band signals RXM-RAWX is read for: (gnssId, sigId) -> (RINEX 3 system letter, RINEX 3
# signal code). sigIds of u-blox 9 (protocol >= 27; F9P interface description R04 appendix B and
# later firmware, pyubx2 ``ubxtypes_decodes.SIGID``; ../shared/reference/multi-gnss.md 1.2).
# Every other pair (L2/L5/E5/E6/B2/B3, SBAS, QZSS L1S and L1C/B, NavIC) is skipped, never mapped
# to a default.
RAWX_SIGNALS: dict[tuple[int, int], tuple[str, str]] = {
    (0, 0): ("G", "1C"),            # GPS L1 C/A
    (2, 0): ("E", "1C"),            # Galileo E1 C (pilot)
    (2, 1): ("E", "1B"),            # Galileo E1 B (data)
    (3, 0): ("C", "2I"),            # BeiDou B1I D1 (MEO/IGSO)
    (3, 1): ("C", "2I"),            # BeiDou B1I D2 (GEO)
    (3, 5): ("C", "1P"),            # BeiDou B1C pilot (BeiDou-3, 1575.42 MHz)
    (3, 6): ("C", "1D"),            # BeiDou B1C data
    (5, 0): ("J", "1C"),            # QZSS L1 C/A
    (6, 0): ("R", "1C"),            # GLONASS L1OF (FDMA, channel from freqId)
}
# the way back, for the encoders: (system, signal) -> (gnssId, sigId); BeiDou B1I of a GEO is
# sigId 1 (D2), which ``codec.rawx_from_epoch`` sets from the PRN
RAWX_IDS: dict[tuple[str, str], tuple[int, int]] = {}
for _ids, _sig in RAWX_SIGNALS.items():
    RAWX_IDS.setdefault(_sig, _ids)
# RAWX version 0 (u-blox 8, protocol < 27): byte 22 is reserved and the signal follows from
# gnssId: the L1 C/A-type signal, Galileo E1 B+C, BeiDou B1I (RTKLIB's reading of M8 RAWX)
RAWX_SIGNALS_V0: dict[int, tuple[str, str]] = {
    0: ("G", "1C"), 2: ("E", "1X"), 3: ("C", "2I"), 5: ("J", "1C"), 6: ("R", "1C"),
}
# svId ranges per system (UBX satellite numbering; QZSS svId 1-10 = PRN 193-202, the RINEX
# J01-J10; BeiDou to 63, the GEOs 59-63 included; GLONASS 255 = slot not yet known: skipped)
SV_RANGE = {"G": (1, 32), "E": (1, 36), "C": (1, 63), "J": (1, 10), "R": (1, 32)}
GLONASS_FREQ_ID_OFFSET = 7          # RAWX/SFRBX freqId = GLONASS frequency channel + 7

# RXM-SFRBX navigation messages decoded: (gnssId, sigId) -> message (``parser`` dispatches
# on it; u-blox 8 sends sigId 0 for all, i.e. GPS/QZSS LNAV, Galileo I/NAV, BeiDou D1/D2)
SFRBX_MESSAGES: dict[tuple[int, int], str] = {
    (0, 0): "lnav",                 # GPS L1 C/A LNAV
    (5, 0): "qzss_lnav",            # QZSS L1 C/A LNAV (the GPS layout)
    (2, 0): "inav", (2, 1): "inav",  # Galileo I/NAV on E1-B (sigId 0 on u-blox 8)
    (2, 5): "inav",                 # Galileo I/NAV on E5b-I (same words)
    (3, 0): "d1d2", (3, 1): "d1d2",  # BeiDou D1/D2 on B1I
    (3, 2): "d1d2", (3, 3): "d1d2",  # ... on B2I
    (3, 4): "d1d2", (3, 10): "d1d2",  # ... on B3I (the real F9-class log)
    (3, 6): "cnav1",                # BeiDou B-CNAV1 on B1C data
}
LOCKTIME_MAX_MS = 64500             # RAWX locktime saturates here
CP_STD_INVALID = 15                 # RAWX cpStdev index meaning "no estimate"
TIMEREF_GPS = 1                     # CFG-RATE timeRef

# ---- layouts of the payloads coded with struct ---------------------------------------------------

_STRUCT_CODES = {"U1": "B", "I1": "b", "X1": "B", "U2": "H", "I2": "h", "X2": "H",
                 "U4": "I", "I4": "i", "X4": "I", "R4": "f", "R8": "d"}

RAWX_HEAD = (
    ("rcv_tow_s", "R8", "rcvTow"),
    ("week", "U2", "week"),
    ("leap_s", "I1", "leapS"),
    ("num_meas", "U1", "numMeas"),
    ("rec_stat", "X1", "recStat"),            # bit0 leapSec, bit1 clkReset
    ("version", "U1", "version"),
    ("reserved", "S2", "reserved1"),
)
RAWX_MEAS = (                                  # repeated num_meas times
    ("pr_m", "R8", "prMes"),
    ("cp_cyc", "R8", "cpMes"),
    ("do_hz", "R4", "doMes"),
    ("gnss_id", "U1", "gnssId"),
    ("sv_id", "U1", "svId"),
    ("sig_id", "U1", "sigId"),
    ("freq_id", "U1", "freqId"),
    ("locktime_ms", "U2", "locktime"),
    ("cno_dbhz", "U1", "cno"),
    ("pr_std", "X1", "prStdev"),              # bits 3..0: 0.01 * 2^n m
    ("cp_std", "X1", "cpStdev"),              # bits 3..0: 0.004 * n cycles, 15 invalid
    ("do_std", "X1", "doStdev"),              # bits 3..0: 0.002 * 2^n Hz
    ("trk_stat", "X1", "trkStat"),            # bit0 prValid, bit1 cpValid, bit2 halfCyc, bit3 subHalfCyc
    ("reserved", "U1", "reserved2"),
)
SFRBX_HEAD = (                                 # then num_words x U4 data words
    ("gnss_id", "U1", "gnssId"),
    ("sv_id", "U1", "svId"),
    ("sig_id", "U1", "sigId"),
    ("freq_id", "U1", "freqId"),
    ("num_words", "U1", "numWords"),
    ("chn", "U1", "chn"),
    ("version", "U1", "version"),
    ("reserved", "U1", "reserved0"),
)
SFRBX_MAX_WORDS = 255
NAV_PVT = (
    ("itow_ms", "U4", "iTOW"),
    ("year", "U2", "year"),
    ("month", "U1", "month"),
    ("day", "U1", "day"),
    ("hour", "U1", "hour"),
    ("minute", "U1", "min"),
    ("second", "U1", "second"),
    ("valid", "X1", "valid"),
    ("t_acc_ns", "U4", "tAcc"),
    ("nano_ns", "I4", "nano"),
    ("fix_type", "U1", "fixType"),            # 0 none, 1 DR, 2 2D, 3 3D, 4 GNSS+DR, 5 time only
    ("flags", "X1", "flags"),                 # bit0 gnssFixOK
    ("flags2", "X1", "flags2"),
    ("num_sv", "U1", "numSV"),
    ("lon_1e7deg", "I4", "lon"),
    ("lat_1e7deg", "I4", "lat"),
    ("height_mm", "I4", "height"),            # above the ellipsoid
    ("hmsl_mm", "I4", "hMSL"),
    ("h_acc_mm", "U4", "hAcc"),
    ("v_acc_mm", "U4", "vAcc"),
    ("vel_n_mmps", "I4", "velN"),
    ("vel_e_mmps", "I4", "velE"),
    ("vel_d_mmps", "I4", "velD"),
    ("g_speed_mmps", "I4", "gSpeed"),
    ("head_mot_1e5deg", "I4", "headMot"),
    ("s_acc_mmps", "U4", "sAcc"),
    ("head_acc_1e5deg", "U4", "headAcc"),
    ("p_dop_001", "U2", "pDOP"),
    ("flags3", "X2", "flags3"),               # u-blox 9: bit0 invalidLlh; reserved on u-blox 8
    ("reserved", "S4", "reserved0"),
    ("head_veh_1e5deg", "I4", "headVeh"),
    ("mag_dec_001deg", "I2", "magDec"),
    ("mag_acc_001deg", "U2", "magAcc"),
)
AID_EPH_HEAD = (
    ("svid", "U4", "svid"),
    ("how", "U4", "how"),                     # hand-over word of subframe 1; 0: no ephemeris follows
)
AID_EPH_WORDS = 24                             # optional: SF1D0..SF3D7, U4 each (drivers.gnss.lnav)
ACK = (
    ("cls", "U1", "clsID"),
    ("msg_id", "U1", "msgID"),
)


def struct_of(layout) -> struct.Struct:
    """The little-endian ``struct.Struct`` of a layout table."""
    codes = []
    for _, tp, _ in layout:
        codes.append(f"{tp[1:]}s" if tp.startswith("S") else _STRUCT_CODES[tp])
    return struct.Struct("<" + "".join(codes))


RAWX_HEAD_STRUCT = struct_of(RAWX_HEAD)          # 16 bytes
RAWX_MEAS_STRUCT = struct_of(RAWX_MEAS)          # 32 bytes
SFRBX_HEAD_STRUCT = struct_of(SFRBX_HEAD)        # 8 bytes
NAV_PVT_STRUCT = struct_of(NAV_PVT)              # 92 bytes
AID_EPH_HEAD_STRUCT = struct_of(AID_EPH_HEAD)    # 8 bytes
AID_EPH_WORDS_STRUCT = struct.Struct(f"<{AID_EPH_WORDS}I")
ACK_STRUCT = struct_of(ACK)                      # 2 bytes

NAV_PVT_LEN = NAV_PVT_STRUCT.size
AID_EPH_LENGTHS = (AID_EPH_HEAD_STRUCT.size, AID_EPH_HEAD_STRUCT.size + AID_EPH_WORDS_STRUCT.size)   # 8, 104


# ---- payload lengths: the rules as a table ----------------------------------------------------

@dataclass(frozen=True)
class LengthRule:
    """The payload lengths a message can have: ``fixed + k * block`` bytes with ``0 <= k <=
    most`` (``block`` 0: exactly ``fixed``), or one of ``extra``."""

    fixed: int
    block: int = 0
    most: int = 0
    extra: tuple[int, ...] = ()

    def allows(self, length: int) -> bool:
        if length in self.extra:
            return True
        k, rest = divmod(length - self.fixed, self.block) if self.block else (0, length - self.fixed)
        return rest == 0 and 0 <= k <= self.most


# every message the parser decodes; a frame of one of them with another length is not a frame
# (counted ``bad_length`` before its payload is waited for, so a corrupted length field holds
# nothing back). Other messages may have any length up to framing.MAX_PAYLOAD.
LENGTH_RULES: dict[tuple[int, int], LengthRule] = {
    MSGIDS["RXM-RAWX"]: LengthRule(RAWX_HEAD_STRUCT.size, RAWX_MEAS_STRUCT.size, 255),    # numMeas U1
    MSGIDS["RXM-SFRBX"]: LengthRule(SFRBX_HEAD_STRUCT.size, 4, SFRBX_MAX_WORDS),
    MSGIDS["NAV-PVT"]: LengthRule(NAV_PVT_LEN),
    MSGIDS["ACK-ACK"]: LengthRule(ACK_STRUCT.size),
    MSGIDS["ACK-NAK"]: LengthRule(ACK_STRUCT.size),
    MSGIDS["AID-EPH"]: LengthRule(AID_EPH_HEAD_STRUCT.size, AID_EPH_WORDS_STRUCT.size, 1,
                                  extra=(0, 1)),                      # 0, 1: polls (host -> receiver)
}


def length_possible(cls: int, mid: int, length: int) -> bool:
    """Whether a payload length fits the rule of its message (:data:`LENGTH_RULES`; any length
    for a message without one)."""
    rule = LENGTH_RULES.get((cls, mid))
    return rule is None or rule.allows(length)
