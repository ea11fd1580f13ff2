"""u-blox UBX receivers (u-blox 8 and 9): the driver of receiver type ``ubx``.

Facts: ../shared/reference/device-formats.md section 1 (frame, RAWX and SFRBX tables), the
u-blox interface descriptions for NAV-PVT and AID-EPH, pyubx2's message tables. Every field is
little-endian.

=================  ================================================================================
module             what
=================  ================================================================================
``messages``       the messages used, as tables: identities, payload layouts, length rules, and
                   which engine (struct or pyubx2) reads and writes each, with the measurements
``records``        raw records, one per payload (``RawxRaw``, ``SfrbxRaw``, ``NavPvtRaw`` ...)
``framing``        checksum, frame building, the incremental framer (never raises, resyncs, counts)
``codec``          payload <-> record (struct or pyubx2), record <-> ``core.frames`` typed frames
``parser``         :class:`UbxParser`: frames -> ``GnssEpoch``, ``KeplerEphemeris``, ``ReceiverPosition``
``config``         start-up configuration (CFG-VALSET / CFG-RATE + CFG-MSG, the AID-EPH poll)
``simulated``      the simulated receiver (``drivers.gnss.simulated``)
=================  ================================================================================

The driver interface (``drivers.gnss``): :class:`Options`, :func:`parser`, :func:`configure`,
``SimulatedOptions``, ``SimulatedReceiver``; the other names below are the package's public
interface for the tests and the simulator.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from core.params import check
from drivers.gnss.replies import start_configuration
from drivers.gnss.ubx.codec import (aid_eph_from_ephemeris, aid_eph_poll, decode_ack, decode_aid_eph,
                                    decode_aid_eph_poll, decode_nav_pvt, decode_rawx, decode_sfrbx,
                                    encode_ack, encode_aid_eph, encode_nav_pvt, encode_rawx,
                                    encode_sfrbx, ephemeris_from_aid_eph, nav_pvt_from_position,
                                    position_from_nav_pvt, rawx_from_epoch, rawx_payload)
from drivers.gnss.ubx.config import PORTS, SIGNAL_SYSTEMS, run_configuration
from drivers.gnss.ubx.framing import HEADER_LEN, MAX_PAYLOAD, SYNC, UbxFramer, checksum, encode_frame
from drivers.gnss.ubx.messages import (AID_EPH_LENGTHS, CLS_ACK, CLS_AID, CLS_CFG, CLS_MON, CLS_NAV,
                                       CLS_RXM, CP_STD_INVALID, GNSS_GPS, ID_ACK_ACK, ID_ACK_NAK,
                                       ID_AID_EPH, ID_CFG_MSG, ID_CFG_RATE, ID_CFG_VALSET, ID_NAV_PVT,
                                       ID_RXM_RAWX, ID_RXM_SFRBX, LOCKTIME_MAX_MS, NAV_PVT_LEN,
                                       SIG_GPS_L1CA, UBX_CLASSES)
from drivers.gnss.ubx.parser import ALL_SYSTEMS, UbxParser
from drivers.gnss.ubx.records import AidEphRaw, NavPvtRaw, RawxMeas, RawxRaw, SfrbxRaw, UbxAck
from drivers.gnss.ubx.simulated import SimulatedOptions, SimulatedReceiver

__all__ = [
    "ALL_SYSTEMS", "AID_EPH_LENGTHS", "AidEphRaw", "CLS_ACK", "CLS_AID", "CLS_CFG", "CLS_MON", "CLS_NAV", "CLS_RXM",
    "CP_STD_INVALID", "GNSS_GPS", "HEADER_LEN", "ID_ACK_ACK", "ID_ACK_NAK", "ID_AID_EPH", "ID_CFG_MSG",
    "ID_CFG_RATE", "ID_CFG_VALSET", "ID_NAV_PVT", "ID_RXM_RAWX", "ID_RXM_SFRBX", "LOCKTIME_MAX_MS",
    "MAX_PAYLOAD", "NAV_PVT_LEN", "NavPvtRaw", "Options", "PORTS", "SIGNAL_SYSTEMS", "RawxMeas", "RawxRaw", "SIG_GPS_L1CA", "SYNC", "SfrbxRaw",
    "SimulatedOptions", "SimulatedReceiver",
    "UBX_CLASSES", "UbxAck", "UbxFramer", "UbxParser", "aid_eph_from_ephemeris", "aid_eph_poll",
    "checksum", "configure", "decode_ack", "decode_aid_eph", "decode_aid_eph_poll", "decode_nav_pvt",
    "decode_rawx", "decode_sfrbx", "encode_ack", "encode_aid_eph", "encode_frame", "encode_nav_pvt",
    "encode_rawx", "encode_sfrbx", "ephemeris_from_aid_eph", "nav_pvt_from_position", "parser",
    "position_from_nav_pvt", "rawx_from_epoch", "rawx_payload",
]


@dataclass(frozen=True)
class Options:
    """The u-blox keys of a daemon ``[gnss.x]`` table (``type = "ubx"``)."""

    ubx_generation: Literal["auto", "9", "8"] = "auto"   # CFG-VALSET (9) or CFG-MSG/CFG-RATE (8)
    ubx_ports: tuple[str, ...] = ("UART1", "USB")       # u-blox 9 interfaces to enable output on

    def __post_init__(self):
        check(len(self.ubx_ports) > 0 and all(p in PORTS for p in self.ubx_ports),
              "ubx_ports", "a non-empty array of " + ", ".join(PORTS))

    def configure_options(self) -> dict:
        """This type's keyword options of :func:`configure` (timeout and retries come from the table)."""
        return {"generation": self.ubx_generation, "ports": tuple(self.ubx_ports)}


def parser(receiver_id: str, systems: tuple[str, ...] = ALL_SYSTEMS) -> UbxParser:
    """The parser of one port: observations and ephemerides of ``systems`` (RINEX letters; all
    it decodes by default, and the core uses those of ``[gnss_dd] systems``)."""
    return UbxParser(receiver_id, systems=systems)


def configure(reader, **options) -> None:
    """On-open hook: configure the receiver (``drivers.gnss.ubx.config``) without blocking the reader.

    ``options`` go to :func:`drivers.gnss.ubx.config.run_configuration`: ``generation`` ("auto",
    "9", "8"), ``ports`` (u-blox 9 interfaces, default UART1 and USB), ``meas_period_ms``,
    ``timeout_s``, ``retries``, ``systems`` (the RINEX letters whose signals to enable, among
    :data:`SIGNAL_SYSTEMS`; the pipeline passes those of ``[gnss_dd] systems``); a bad value ends
    the run as ``failed`` with the reason in ``config_status``. Bind them with
    ``functools.partial(configure, ports=("UART2",))``.
    """
    start_configuration(reader, run_configuration, **options)
