"""The u-blox signal configuration driven by [gnss_dd] systems: the u-blox 9 CFG-SIGNAL keys
(read back by pyubx2 in SET mode and against the key ids of the interface description), the
B1C fallback, u-blox 8 CFG-GNSS (read back by pyubx2), ACK/NAK/silence handling, and the
pipeline passing the configured systems to the hook."""

from __future__ import annotations

import struct

import pytest
from pyubx2 import SET, UBXReader

from drivers.gnss import ubx
from drivers.gnss.replies import ReplyQueue
from drivers.gnss.ubx.config import (BDS_B1C_KEY, cfg_gnss_command, run_configuration,
                                     signal_valset_commands)

# CFG-SIGNAL key ids (u-blox F9 HPG interface description, configuration items CFG-SIGNAL-*)
KEY_IDS = {"CFG_SIGNAL_GPS_ENA": 0x1031001F, "CFG_SIGNAL_GPS_L1CA_ENA": 0x10310001,
           "CFG_SIGNAL_GAL_ENA": 0x10310021, "CFG_SIGNAL_GAL_E1_ENA": 0x10310007,
           "CFG_SIGNAL_BDS_ENA": 0x10310022, "CFG_SIGNAL_BDS_B1_ENA": 0x1031000D,
           "CFG_SIGNAL_BDS_B1C_ENA": 0x1031000F, "CFG_SIGNAL_QZSS_ENA": 0x10310024,
           "CFG_SIGNAL_QZSS_L1CA_ENA": 0x10310012}


def _frames(buf: bytearray) -> list[bytes]:
    out = []
    while (i := buf.find(ubx.SYNC)) >= 0 and len(buf) >= i + 8:
        n = 8 + (buf[i + 4] | buf[i + 5] << 8)
        if len(buf) < i + n:
            break
        out.append(bytes(buf[i:i + n]))
        del buf[:i + n]
    return out


class Receiver:
    """A fake u-blox: ``generation`` 8 NAKs every CFG-VALSET; a VALSET holding a key id of
    ``unknown`` is NAKed (a firmware without that signal); CFG-GNSS is NAKed if ``no_cfg_gnss``."""

    def __init__(self, generation=9, unknown=(), no_cfg_gnss=False, silent_signals=False):
        self.generation, self.unknown, self.no_cfg_gnss = generation, set(unknown), no_cfg_gnss
        self.silent_signals = silent_signals
        self.commands: list[bytes] = []
        self._buf = bytearray()

    def reply(self, data: bytes) -> bytes:
        self._buf += data
        out = b""
        for f in _frames(self._buf):
            self.commands.append(f)
            if f[2] != ubx.CLS_CFG:
                continue
            payload = f[6:-2]
            keys = {struct.unpack_from("<I", payload, k)[0] for k in range(4, len(payload) - 3)} if f[3] == 0x8A else set()
            signals = f[3] == 0x3E or (f[3] == 0x8A and any(k >> 16 == 0x1031 for k in keys))
            if signals and self.silent_signals:
                continue
            refuse = (self.generation == 8 and f[3] == 0x8A) or bool(keys & self.unknown) \
                or (f[3] == 0x3E and self.no_cfg_gnss)
            out += ubx.encode_ack(f[2], f[3], not refuse)
        return out


def _configure(rx: Receiver, **kw) -> dict:
    replies = ReplyQueue()
    p = ubx.UbxParser()
    p.replies = replies
    return run_configuration(lambda data: p.feed(rx.reply(data)), replies, timeout_s=0.05, **kw)


def _valset_items(frame: bytes) -> dict:
    msg = UBXReader.parse(frame, msgmode=SET)
    assert msg.identity == "CFG-VALSET" and msg.ram == 1 and msg.bbr == 0 and msg.flash == 0
    return {k: v for k, v in vars(msg).items() if k.startswith("CFG_SIGNAL")}


def test_u_blox_9_enables_the_configured_systems_l1_signals():
    rx = Receiver(9)
    st = _configure(rx, systems=("G", "E", "C", "J"))
    assert st["state"] == "ok" and st["generation"] == "9" and st["signals"] == "ok"
    assert [s["msg"] for s in st["steps"]] == ["CFG-VALSET", "CFG-VALSET signals"]
    items = _valset_items(rx.commands[1])
    want = {k for k in KEY_IDS if k != BDS_B1C_KEY}
    assert items == dict.fromkeys(want, 1)
    payload = rx.commands[1][6:-2]
    ids = {struct.unpack_from("<I", payload, 4 + 5 * k)[0] for k in range(len(want))}
    assert ids == {KEY_IDS[k] for k in want}                  # 4-byte id + 1-byte value (L) each


def test_u_blox_9_without_b1i_gets_b1c_and_a_refusal_does_not_fail_the_start():
    rx = Receiver(9, unknown={KEY_IDS["CFG_SIGNAL_BDS_B1_ENA"]})
    st = _configure(rx, systems=("G", "C"))
    assert st["signals"] == "ok" and [s["result"] for s in st["steps"]] == ["ack", "nak", "ack"]
    assert _valset_items(rx.commands[2]) == dict.fromkeys(
        ["CFG_SIGNAL_GPS_ENA", "CFG_SIGNAL_GPS_L1CA_ENA", "CFG_SIGNAL_BDS_ENA", BDS_B1C_KEY], 1)
    rx = Receiver(9, unknown={KEY_IDS["CFG_SIGNAL_BDS_B1_ENA"], KEY_IDS[BDS_B1C_KEY]})
    st = _configure(rx, systems=("G", "C"))
    assert st["state"] == "ok" and st["signals"] == "nak"
    st = _configure(Receiver(9, silent_signals=True), systems=("G", "E"), retries=1)
    assert st["state"] == "ok" and st["signals"] == "timeout"
    assert [s["msg"] for s in st["steps"]] == ["CFG-VALSET", "CFG-VALSET signals"]    # no BeiDou: no B1C try


def test_without_systems_the_signals_are_left_alone():
    rx = Receiver(9)
    st = _configure(rx)
    assert st["signals"] is None and len(rx.commands) == 1
    rx = Receiver(8)
    st = _configure(rx)
    assert st["signals"] is None and not any(c[3] == 0x3E for c in rx.commands)


def _blocks(frame: bytes) -> dict[int, tuple[int, int, int, int]]:
    msg = UBXReader.parse(frame, msgmode=SET)
    assert msg.identity == "CFG-GNSS" and msg.msgVer == 0 and msg.numTrkChUse == 0xFF
    out = {}
    for k in range(1, msg.numConfigBlocks + 1):
        g = lambda name: getattr(msg, f"{name}_{k:02d}")
        gid = {"GPS": 0, "SBAS": 1, "Galileo": 2, "BeiDou": 3, "IMES": 4, "QZSS": 5, "GLONASS": 6}.get(g("gnssId"), g("gnssId"))
        out[gid] = (g("enable"), g("sigCfMask"), g("resTrkCh"), g("maxTrkCh"))
    return out


def test_u_blox_8_cfg_gnss_blocks():
    rx = Receiver(8)
    st = _configure(rx, systems=("G", "E", "C", "J"))
    assert st["state"] == "ok" and st["generation"] == "8" and st["signals"] == "ok"
    assert [s["msg"] for s in st["steps"]][-1] == "CFG-GNSS"
    gnss = next(c for c in rx.commands if c[2:4] == b"\x06\x3e")
    assert rx.commands.index(gnss) > rx.commands.index(ubx.aid_eph_poll())     # the poll first
    b = _blocks(gnss)
    assert {k: v[0] for k, v in b.items()} == {0: 1, 1: 1, 2: 1, 3: 1, 4: 0, 5: 1, 6: 0}   # 3 major: no GLONASS
    assert all(v[1] == 0x01 and 0 <= v[2] <= v[3] for v in b.values())
    # fewer than three major systems leave GLONASS on; QZSS brings GPS along
    assert {k: v[0] for k, v in _blocks(cfg_gnss_command(("E", "J"))).items()} == \
        {0: 1, 1: 1, 2: 1, 3: 0, 4: 0, 5: 1, 6: 1}
    st = _configure(Receiver(8, no_cfg_gnss=True), systems=("G",))
    assert st["state"] == "ok" and st["signals"] == "nak"


def test_bad_systems_are_refused():
    with pytest.raises(ValueError):
        signal_valset_commands(("G", "R"))
    with pytest.raises(ValueError):
        cfg_gnss_command(())
    with pytest.raises(ValueError):
        _configure(Receiver(9), systems=("X",))


def test_the_pipeline_passes_the_configured_systems_to_the_u_blox_hook():
    from service.config import from_dict
    from service.pipeline import Pipeline
    gnss = {"a": {"type": "ubx", "port": "loop://"}, "b": {"type": "ashtech", "port": "loop://"}}
    spec = Pipeline(from_dict({"gnss": gnss}, "f.toml")).ports
    assert spec["gnss_a"].on_open.keywords["systems"] == ("G", "E", "C", "J")      # the default: all four
    assert "systems" not in spec["gnss_b"].on_open.keywords                      # Ashtech: GPS only
    cfg = from_dict({"gnss": gnss, "gnss_dd": {"systems": ["qzss", "gps"]}}, "f.toml")
    assert Pipeline(cfg).ports["gnss_a"].on_open.keywords["systems"] == ("G", "J")
