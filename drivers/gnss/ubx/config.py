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
              clock: Callable[[], float] = time.monotonic) -> dict:
    """Configure a u-blox receiver; returns the status dict (see ``drivers.gnss.replies``).

    ``generation`` is ``"9"``, ``"8"`` or ``"auto"``. The result has ``state`` ``"ok"`` /
    ``"failed"``, ``generation`` (the command set that succeeded, or None), ``steps``,
    ``error`` and ``aid_eph_poll`` (True when the AID-EPH poll was sent: u-blox 8 set only).
    """
    if generation not in ("auto", "9", "8"):
        raise ValueError(f"generation {generation!r}: expected 'auto', '9' or '8'")
    steps: list[dict] = []

    def run(name: str, command: bytes) -> bool:
        result, attempts = send_with_reply(write, replies, command, _ack_for(command),
                                           timeout_s=timeout_s, retries=retries, clock=clock)
        steps.append({"msg": name, "result": result, "attempts": attempts})
        return result == "ack"

    if generation in ("auto", "9"):
        if run("CFG-VALSET", valset_command(ports, meas_period_ms)):
            return {"state": "ok", "generation": "9", "steps": steps, "error": "", "aid_eph_poll": False}
        if generation == "9":
            return {"state": "failed", "generation": None, "steps": steps,
                    "error": f"CFG-VALSET: {steps[-1]['result']}"}
    for name, command in legacy_commands(meas_period_ms):
        if not run(name, command):
            return {"state": "failed", "generation": None, "steps": steps,
                    "error": f"{name}: {steps[-1]['result']}"}
    if poll_ephemerides:
        write(aid_eph_poll())
    return {"state": "ok", "generation": "8", "steps": steps, "error": "", "aid_eph_poll": poll_ephemerides}
