"""Raw UBX records: the fields of one payload, in the units of the wire (``messages`` layouts).

``decode_x(payload(encode_x(r))) == r`` for each (``drivers.gnss.ubx.codec``); the typed
frames of ``core.frames`` are made from these by the parser and back by the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class RawxMeas:
    """One RXM-RAWX measurement block (``messages.RAWX_MEAS``)."""

    pr_m: float
    cp_cyc: float
    do_hz: float                    # float32 on the wire
    gnss_id: int
    sv_id: int
    sig_id: int
    freq_id: int
    locktime_ms: int
    cno_dbhz: int
    pr_std: int                     # 4-bit index: 0.01 * 2^n m
    cp_std: int                     # 4-bit index: 0.004 * n cycles, 15 invalid
    do_std: int                     # 4-bit index: 0.002 * 2^n Hz
    trk_stat: int                   # bit0 prValid, bit1 cpValid, bit2 halfCyc, bit3 subHalfCyc
    reserved: int = 0


@dataclass(frozen=True, slots=True)
class RawxRaw:
    """UBX-RXM-RAWX (``messages.RAWX_HEAD``; ``num_meas`` is ``len(meas)``)."""

    rcv_tow_s: float
    week: int
    leap_s: int
    rec_stat: int                   # bit0 leapSec, bit1 clkReset
    version: int
    meas: tuple[RawxMeas, ...]
    reserved: bytes = b"\x00\x00"


@dataclass(frozen=True, slots=True)
class SfrbxRaw:
    """UBX-RXM-SFRBX (``messages.SFRBX_HEAD``; ``num_words`` is ``len(words)``)."""

    gnss_id: int
    sv_id: int
    sig_id: int
    freq_id: int
    chn: int
    version: int
    words: tuple[int, ...]
    reserved: int = 0


@dataclass(frozen=True, slots=True)
class NavPvtRaw:
    """UBX-NAV-PVT, raw fields and units as on the wire (``messages.NAV_PVT``, same order)."""

    itow_ms: int
    year: int
    month: int
    day: int
    hour: int
    minute: int
    second: int
    valid: int
    t_acc_ns: int
    nano_ns: int
    fix_type: int                   # 0 none, 1 DR, 2 2D, 3 3D, 4 GNSS+DR, 5 time only
    flags: int                      # bit0 gnssFixOK
    flags2: int
    num_sv: int
    lon_1e7deg: int
    lat_1e7deg: int
    height_mm: int                  # above the ellipsoid
    hmsl_mm: int
    h_acc_mm: int
    v_acc_mm: int
    vel_n_mmps: int
    vel_e_mmps: int
    vel_d_mmps: int
    g_speed_mmps: int
    head_mot_1e5deg: int
    s_acc_mmps: int
    head_acc_1e5deg: int
    p_dop_001: int
    flags3: int                     # u-blox 9: bit0 invalidLlh; reserved on u-blox 8
    reserved: bytes
    head_veh_1e5deg: int
    mag_dec_001deg: int
    mag_acc_001deg: int


@dataclass(frozen=True, slots=True)
class AidEphRaw:
    """UBX-AID-EPH (``messages.AID_EPH_HEAD``); ``words`` is () or the 24 data words."""

    svid: int
    how: int
    words: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True)
class UbxAck:
    """UBX-ACK-ACK (``ack`` True) or ACK-NAK for the command of class ``cls``, id ``msg_id``."""

    cls: int
    msg_id: int
    ack: bool
    t_rx_ns: int = 0
