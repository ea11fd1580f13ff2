"""`compass run` with one u-blox and one Ashtech receiver on pseudo-terminals.

Fake receivers in this process (built from the drivers' encoders) answer the daemon's
configuration commands like the devices and then stream epochs, positions and ephemerides.
The daemon's status over zenoh must show, per receiver, the configuration outcome and the
epoch / ephemeris / position counts, with no parse error; SIGTERM ends it with status 0.
The configuration's reply wait is set so long that the counts cannot depend on the machine's
speed (:data:`REPLY_WAIT`).
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from pathlib import Path

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition, SatObservation
from drivers.gnss import ashtech, lnav, ubx
from procs import Subscription, sigterm

WEEK, T0 = 2381, 408600.0
SFRBX = Path(__file__).parent / "data" / "ubx_f9p_walk" / "gnss_1730_gps_l1_sfrbx.ubx"


def _ephemerides():
    """The real excerpt's ephemerides, through the UBX parser (the excerpt has no RAWX)."""
    return [f for f in ubx.UbxParser("a", week_hint=WEEK).feed(SFRBX.read_bytes())
            if isinstance(f, KeplerEphemeris)]


def _epoch(k: int) -> GnssEpoch:
    sats = tuple(SatObservation(prn=p, pseudorange_m=2.1e7 + 1000.0 * p, carrier_phase_cyc=1.1e8 + k,
                                doppler_hz=-100.0, cn0_dbhz=45.0, lock_time_s=float(k))
                 for p in (10, 23, 27, 32))
    return GnssEpoch("x", WEEK, T0 + k, 0, sats)


POS = (-1_288_000.0, -4_720_000.0, 4_080_000.0)


def ubx_epoch(k: int, ephs) -> bytes:
    ep = _epoch(k)
    out = [ubx.encode_rawx(ubx.rawx_from_epoch(ep)),
           ubx.encode_nav_pvt(ubx.nav_pvt_from_position(ReceiverPosition("x", ep.tow_s, POS), WEEK))]
    if k < 3:                                   # subframe k+1 of each satellite's ephemeris
        for eph in ephs:
            words = lnav.encode_subframes(eph, T0 - T0 % 30)[k]
            out.append(ubx.encode_sfrbx(ubx.SfrbxRaw(0, eph.prn, 0, 0, 1, 2, tuple(words))))
    return b"".join(out)


def ashtech_epoch(k: int, ephs) -> bytes:
    ep = _epoch(k)
    out = [ashtech.encode_pbn(ashtech.pbn_from_position(ReceiverPosition("x", ep.tow_s, POS)))]
    out += [ashtech.encode_mca(r) for r in ashtech.mca_records_from_epoch(ep)]
    out += [ashtech.encode_snv(ashtech.snv_from_ephemeris(eph, ep.tow_s)) for eph in ephs]
    return b"".join(out)


# Each command waits for its reply up to the longest timeout the configuration allows and is
# sent once: a slow machine cannot turn a late reply into a timeout and a resent command, so
# the exact ACK / NAK / timeout counts below do not race the fake receivers' threads.
REPLY_WAIT = "config_timeout_s = 30.0\nconfig_retries = 0"


class FakeReceiver(threading.Thread):
    """The device end of a pty: answers commands, then streams an epoch every 0.1 s."""

    def __init__(self, kind: str):
        super().__init__(daemon=True)
        self.kind = kind
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.path = os.ttyname(self.slave)
        self.stop = threading.Event()
        self.commands = 0
        self.ephs = _ephemerides()

    def _answer(self, buf: bytearray) -> bytes:
        out = b""
        if self.kind == "ubx":
            while (i := buf.find(ubx.SYNC)) >= 0 and len(buf) >= i + 8:
                n = 8 + (buf[i + 4] | buf[i + 5] << 8)
                if len(buf) < i + n:
                    break
                frame = bytes(buf[i:i + n])
                del buf[:i + n]
                self.commands += 1
                out += ubx.encode_ack(frame[2], frame[3], True)
        else:
            while b"\n" in buf:
                line, _, rest = bytes(buf).partition(b"\n")
                buf[:] = rest
                if line.startswith(b"$PASHS"):
                    self.commands += 1
                    out += ashtech.reply_bytes(True)
        return out

    def run(self):
        buf, k, next_t = bytearray(), 0, 0.0
        while not self.stop.is_set():
            if select.select([self.master], [], [], 0.01)[0]:
                buf += os.read(self.master, 4096)
                reply = self._answer(buf)
                if reply:
                    os.write(self.master, reply)
            if self.commands and time.monotonic() >= next_t:   # the daemon has the port open
                next_t = time.monotonic() + 0.1
                make = ubx_epoch if self.kind == "ubx" else ashtech_epoch
                os.write(self.master, make(k, self.ephs))
                k += 1

    def close(self):
        self.stop.set()
        self.join(2.0)
        os.close(self.master)
        os.close(self.slave)


def test_daemon_shows_both_receivers_in_status(tmp_path, free_port, compass):
    rx = {"a": FakeReceiver("ubx"), "b": FakeReceiver("ashtech")}
    for r in rx.values():
        r.start()
    zport = free_port()
    cfg = tmp_path / "compass.toml"
    cfg.write_text(f"""\
device_id = "gnsstest"
[zenoh]
listen = ["tcp/127.0.0.1:{zport}"]
[gnss.a]
type = "ubx"
port = "{rx['a'].path}"
{REPLY_WAIT}
[gnss.b]
type = "ashtech"
port = "{rx['b'].path}"
{REPLY_WAIT}
[recorder]
enabled = false
[state]
dir = "{tmp_path / 'state'}"
""")
    daemon = compass("run", "--config", cfg)

    def done(st):
        ports = st["ports"]
        return all(ports[f"gnss_{r}"].get(k, 0) >= n for r in "ab"
                   for k, n in (("epochs", 10), ("ephemerides", 4), ("positions", 10), ("config_ok", 1)))

    sub = Subscription(zport, "compass/gnsstest/status")
    try:
        sub.wait(lambda got: got["status"] and done(got["status"][-1]), 60)
    finally:
        sub.close()
        alive = daemon.poll() is None
        [rc] = sigterm(daemon)
        for r in rx.values():
            r.close()
    assert alive and rc == 0, daemon.stderr.read()
    with sub.lock:
        st = sub.samples["status"][-1]
    assert done(st), st["ports"]
    a, b = st["ports"]["gnss_a"], st["ports"]["gnss_b"]
    print(f"\ngnss_a: {({k: a[k] for k in ('epochs', 'ephemerides', 'positions', 'config_ok', 'config_acks')})}"
          f"\ngnss_b: {({k: b[k] for k in ('epochs', 'ephemerides', 'positions', 'config_ok', 'config_acks')})}")
    assert a["state"] == b["state"] == "open"
    # u-blox: the CFG-VALSET of the messages, then the one of the [gnss_dd] systems' signals
    assert (a["config_acks"], a["config_naks"], a["config_timeouts"]) == (2, 0, 0)
    assert (b["config_acks"], b["config_naks"], b["config_timeouts"]) == (4, 0, 0)     # RCI + 3 RAW
    assert (rx["a"].commands, rx["b"].commands) == (2, 4)     # what the receivers were sent
    for port in (a, b):
        assert port["crc_errors"] == port["resyncs"] == port["skipped_bytes"] == 0
        assert port["config_failed"] == 0
    assert b["layout_mismatch"] == b["mca_no_time"] == 0
    assert a["lnav_parity"] == 0 and a["ephemerides"] == 4
