"""u-blox start-up configuration: RXM-RAWX, RXM-SFRBX and NAV-PVT at 1 Hz, measurement rate 1 Hz.

Two command sets, each acknowledged per message with UBX-ACK-ACK / ACK-NAK:

* u-blox 9 (protocol >= 27): one CFG-VALSET (0x06 0x8A) to the RAM layer with CFG-RATE-MEAS
  = 1000 ms, CFG-RATE-NAV = 1, CFG-RATE-TIMEREF = GPS and CFG-MSGOUT-UBX_{RXM_RAWX, RXM_SFRBX,
  NAV_PVT}_<port> = 1 for each interface in ``ports`` (the key ids come from pyubx2's
  configuration database). RAM only: a power cycle restores the receiver's saved settings.
* u-blox 8: CFG-RATE (0x06 0x08: measRate 1000 ms, navRate 1, timeRef GPS) and one CFG-MSG
  (0x06 0x01, the 3-byte form: rate on the port the command arrives on) per message.

``generation="auto"`` sends the u-blox 9 set first and falls back to the u-blox 8 set when it
is refused or unanswered; u-blox 9 firmware still accepts the u-blox 8 messages, so the
fallback also covers a u-blox 9 that refuses one of the keys. Each command is resent on
silence (``retries``); a NAK is final for that command.

Cold start: once a u-blox 8 set is acknowledged, the routine polls UBX-AID-EPH (empty payload:
the receiver answers one AID-EPH per SV from the ephemerides it already holds), so the daemon
need not wait up to 30 s for the broadcast subframes 1-3 of every satellite; the answers are
ordinary frames of the port's parser (``drivers.gnss.ubx``, counters ``aid_eph``/``aid_eph_empty``).
Nothing waits for them: AID-EPH has no ACK, and a receiver without ephemerides answers empty
ones. u-blox 9 has no AID-EPH (its MGA-DBD database dump is opaque), so when the u-blox 9 set
succeeded nothing is polled. ``poll_ephemerides=False`` turns it off.

:func:`run_configuration` needs only ``write(bytes)`` and a :class:`drivers.gnss.replies.ReplyQueue`
that the port's parser fills with :class:`drivers.gnss.ubx.records.UbxAck` frames, so it runs
on any transport; the daemon starts it through the ``drivers.gnss.ubx.configure`` hook.
CFG-VALSET and CFG-RATE are built by pyubx2, CFG-MSG and the AID-EPH poll by ``struct``
(``drivers.gnss.ubx.messages``).

**Signals** (``systems``: the RINEX letters of ``[gnss_dd] systems``; None leaves the receiver's
signal configuration alone). After the message set is acknowledged:

* u-blox 9: a second CFG-VALSET with CFG-SIGNAL-<system>_ENA and the L1-band signal key of each
  configured system (GPS L1CA, GAL E1, BDS B1 (B1I), QZSS L1CA). A receiver that refuses it (a
  firmware without B1I, such as the X20 class) is sent the same with BDS B1C instead; the
  systems not configured are left as they are. Enabling signals restarts the receiver's GNSS
  tracking (u-blox 9 interface description, CFG-SIGNAL).
* u-blox 8: CFG-GNSS (0x06 0x3E) with one block per GNSS, enabling the configured systems (QZSS
  only with GPS), SBAS as by default, IMES off, and GLONASS only while fewer than three of GPS,
  Galileo and BeiDou are configured (an M8 tracks at most three major GNSS at once); the L1
  signal of each (sigCfgMask 0x01) and the channel reservations of the M8 default configuration
  (:data:`M8_CHANNELS`); it follows the AID-EPH poll, which a cold start waits for.

Either way a refused or unanswered signal step does not fail the configuration (the receiver
goes on with the signals it had): the status says ``signals`` = "ok", "nak" or "timeout" (None
when not asked), and the step is in ``steps``. Ashtech receivers stay GPS only.
"""

from __future__ import annotations

import struct
import time
from typing import Any, Callable

from pyubx2 import SET, SET_LAYER_RAM, TXN_NONE, UBXMessage

from drivers.gnss.replies import ReplyQueue, send_with_reply
from drivers.gnss.ubx.codec import aid_eph_poll
from drivers.gnss.ubx.framing import encode_frame
from drivers.gnss.ubx.messages import (CLS_CFG, CLS_NAV, CLS_RXM, ID_CFG_MSG, ID_NAV_PVT, ID_RXM_RAWX,
                                       ID_RXM_SFRBX, TIMEREF_GPS)
from drivers.gnss.ubx.records import UbxAck

OUTPUT_MESSAGES = (("UBX_RXM_RAWX", CLS_RXM, ID_RXM_RAWX), ("UBX_RXM_SFRBX", CLS_RXM, ID_RXM_SFRBX),
                   ("UBX_NAV_PVT", CLS_NAV, ID_NAV_PVT))
PORTS = ("UART1", "UART2", "USB", "I2C", "SPI")
SIGNAL_SYSTEMS = ("G", "E", "C", "J")          # the systems whose signals the configuration enables
# u-blox 9 configuration keys (pyubx2's configuration database names) per system: the system
# and its L1-band signal; BeiDou's alternative for receivers without B1I
SIGNAL_KEYS = {"G": ("CFG_SIGNAL_GPS_ENA", "CFG_SIGNAL_GPS_L1CA_ENA"),
               "E": ("CFG_SIGNAL_GAL_ENA", "CFG_SIGNAL_GAL_E1_ENA"),
               "C": ("CFG_SIGNAL_BDS_ENA", "CFG_SIGNAL_BDS_B1_ENA"),
               "J": ("CFG_SIGNAL_QZSS_ENA", "CFG_SIGNAL_QZSS_L1CA_ENA")}
BDS_B1C_KEY = "CFG_SIGNAL_BDS_B1C_ENA"
ID_CFG_GNSS = 0x3E
# u-blox 8 CFG-GNSS blocks: gnssId -> (resTrkCh, maxTrkCh), the M8 default reservations (GPS,
# GLONASS, QZSS, SBAS as ROS ublox_msgs CfgGNSSBlock lists them; Galileo and BeiDou the M8
# receiver description's defaults as commonly quoted, UNVERIFIED); sigCfgMask 0x01 = L1 signal
M8_CHANNELS = {0: (8, 16), 1: (1, 3), 2: (4, 8), 3: (8, 16), 4: (0, 8), 5: (0, 3), 6: (8, 14)}
_GNSS_IDS = {"G": 0, "E": 2, "C": 3, "J": 5}


def valset_command(ports: tuple[str, ...] = ("UART1", "USB"), meas_period_ms: int = 1000) -> bytes:
    """The u-blox 9 CFG-VALSET frame (RAM layer, no transaction)."""
    unknown = [p for p in ports if p not in PORTS]
    if unknown:
        raise ValueError(f"unknown u-blox interface(s) {unknown}; known: {', '.join(PORTS)}")
    items: list[tuple[str, int]] = [("CFG_RATE_MEAS", meas_period_ms), ("CFG_RATE_NAV", 1),
                                    ("CFG_RATE_TIMEREF", TIMEREF_GPS)]
    for name, _, _ in OUTPUT_MESSAGES:
        items += [(f"CFG_MSGOUT_{name}_{p}", 1) for p in ports]
    return UBXMessage.config_set(SET_LAYER_RAM, TXN_NONE, items).serialize()


def _check_systems(systems) -> tuple[str, ...]:
    bad = [x for x in systems if x not in SIGNAL_SYSTEMS]
    if bad or not systems:
        raise ValueError(f"systems {list(systems)!r}: a non-empty subset of {', '.join(SIGNAL_SYSTEMS)}")
    return tuple(systems)


def signal_valset_commands(systems: tuple[str, ...]) -> list[bytes]:
    """The u-blox 9 CFG-VALSET frames that enable ``systems`` (RAM layer), in the order tried:
    with BeiDou B1I, then (if BeiDou is asked for) with B1C instead."""
    systems = _check_systems(systems)
    items = [(k, 1) for x in systems for k in SIGNAL_KEYS[x]]
    out = [UBXMessage.config_set(SET_LAYER_RAM, TXN_NONE, items).serialize()]
    if "C" in systems:
        alt = [(BDS_B1C_KEY if k == "CFG_SIGNAL_BDS_B1_ENA" else k, v) for k, v in items]
        out.append(UBXMessage.config_set(SET_LAYER_RAM, TXN_NONE, alt).serialize())
    return out


def cfg_gnss_command(systems: tuple[str, ...]) -> bytes:
    """The u-blox 8 CFG-GNSS frame that enables ``systems`` (module docstring)."""
    systems = _check_systems(systems)
    enabled = {_GNSS_IDS[x] for x in systems} | {1}             # SBAS as by default
    if 5 in enabled:
        enabled.add(0)                                          # QZSS only together with GPS
    if len(enabled & {0, 2, 3}) < 3:
        enabled.add(6)                                          # GLONASS while there is room
    blocks = {}
    for k, gnss_id in enumerate(sorted(M8_CHANNELS), 1):
        res, mx = M8_CHANNELS[gnss_id]
        blocks.update({f"gnssId_{k:02d}": gnss_id, f"resTrkCh_{k:02d}": res, f"maxTrkCh_{k:02d}": mx,
                       f"enable_{k:02d}": int(gnss_id in enabled), f"sigCfMask_{k:02d}": 0x01})
    return UBXMessage("CFG", "CFG-GNSS", SET, msgVer=0, numTrkChHw=0, numTrkChUse=0xFF,
                      numConfigBlocks=len(M8_CHANNELS), **blocks).serialize()


def legacy_commands(meas_period_ms: int = 1000) -> list[tuple[str, bytes]]:
    """The u-blox 8 CFG-RATE and CFG-MSG frames, with names for the status."""
    cmds = [("CFG-RATE", UBXMessage("CFG", "CFG-RATE", SET, measRate=meas_period_ms, navRate=1,
                                    timeRef=TIMEREF_GPS).serialize())]
    for name, cls, mid in OUTPUT_MESSAGES:      # the 3-byte CFG-MSG: rate on the port it arrives on
        cmds.append((f"CFG-MSG {name}", encode_frame(CLS_CFG, ID_CFG_MSG, struct.pack("<BBB", cls, mid, 1))))
    return cmds


def _ack_for(command: bytes) -> Callable[[Any], bool | None]:
    cls, mid = command[2], command[3]

    def verdict(reply: Any) -> bool | None:
        if isinstance(reply, UbxAck) and reply.cls == cls and reply.msg_id == mid:
            return reply.ack
        return None
    return verdict


def run_configuration(write: Callable[[bytes], Any], replies: ReplyQueue, *, generation: str = "auto",
              ports: tuple[str, ...] = ("UART1", "USB"), meas_period_ms: int = 1000,
              timeout_s: float = 1.0, retries: int = 2, poll_ephemerides: bool = True,
              systems: tuple[str, ...] | None = None,
              clock: Callable[[], float] = time.monotonic) -> dict:
    """Configure a u-blox receiver; returns the status dict (see ``drivers.gnss.replies``).

    ``generation`` is ``"9"``, ``"8"`` or ``"auto"``; ``systems`` the RINEX letters whose signals
    to enable (None: leave them). The result has ``state`` ``"ok"`` / ``"failed"``,
    ``generation`` (the command set that succeeded, or None), ``steps``, ``error``,
    ``aid_eph_poll`` (True when the AID-EPH poll was sent: u-blox 8 set only) and ``signals``
    (the signal step's outcome, module docstring).
    """
    if generation not in ("auto", "9", "8"):
        raise ValueError(f"generation {generation!r}: expected 'auto', '9' or '8'")
    if systems is not None:
        systems = _check_systems(systems)
    steps: list[dict] = []

    def run(name: str, command: bytes) -> bool:
        result, attempts = send_with_reply(write, replies, command, _ack_for(command),
                                           timeout_s=timeout_s, retries=retries, clock=clock)
        steps.append({"msg": name, "result": result, "attempts": attempts})
        return result == "ack"

    def signals(names_commands) -> str | None:
        if systems is None:
            return None
        for name, command in names_commands:
            if run(name, command):
                return "ok"
        return steps[-1]["result"]

    if generation in ("auto", "9"):
        if run("CFG-VALSET", valset_command(ports, meas_period_ms)):
            sig = signals([(f"CFG-VALSET signals{' (B1C)' if k else ''}", c)
                           for k, c in enumerate(signal_valset_commands(systems))] if systems else [])
            return {"state": "ok", "generation": "9", "steps": steps, "error": "", "aid_eph_poll": False,
                    "signals": sig}
        if generation == "9":
            return {"state": "failed", "generation": None, "steps": steps,
                    "error": f"CFG-VALSET: {steps[-1]['result']}", "signals": None}
    for name, command in legacy_commands(meas_period_ms):
        if not run(name, command):
            return {"state": "failed", "generation": None, "steps": steps,
                    "error": f"{name}: {steps[-1]['result']}", "signals": None}
    if poll_ephemerides:                        # before the signals: the cold start waits on it
        write(aid_eph_poll())
    sig = signals([("CFG-GNSS", cfg_gnss_command(systems))] if systems else [])
    return {"state": "ok", "generation": "8", "steps": steps, "error": "", "aid_eph_poll": poll_ephemerides,
            "signals": sig}
