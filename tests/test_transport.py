"""Serial transport on real pseudo-terminals and loop:// (no mocks)."""

import itertools
import os
import select
import threading
import time
import tty

import pytest

from drivers.imu.bridge import BridgeParser, encode_frame
from drivers.recording import RecordingReader, RecordingWriter
from drivers.transport import PortClosed, SerialReader

WAIT_S = 10.0     # generous bound for a condition to become true (not a speed assertion)


def wait_for(cond, timeout=WAIT_S):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


class Collect:
    def __init__(self):
        self.items = []
        self.lock = threading.Lock()

    def __call__(self, frame, t_rx_ns):
        with self.lock:
            self.items.append((frame, t_rx_ns))


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


@pytest.fixture
def reader_factory():
    readers = []

    def make(*args, **kw):
        r = SerialReader(*args, **kw)
        readers.append(r)
        r.start()
        return r

    yield make
    for r in readers:
        r.stop()
    for r in readers:
        r.join(2.0)
        assert not r.is_alive()


def test_frames_from_pty_with_injected_clock_and_recorder(pty_pair, reader_factory, tmp_path):
    master, path = pty_pair
    ticks = itertools.count(1000, 1000)
    sink = Collect()
    rec = RecordingWriter(tmp_path, session="s")
    r = reader_factory("imu", path, BridgeParser(), sink, recorder=rec, clock=lambda: next(ticks))
    assert wait_for(lambda: r.state == "open")
    sent = [encode_frame(0x12, i, 1000 * i, [i, 2 * i]) for i in range(200)]
    for s in sent:
        os.write(master, s)
    assert wait_for(lambda: len(sink.items) == 200)
    assert [f.seq for f, _ in sink.items] == list(range(200))
    assert all(f.t_rx_ns == t for f, t in sink.items)
    ts = [t for _, t in sink.items]
    assert ts == sorted(ts) and all(t % 1000 == 0 for t in ts)
    st = r.status()
    assert st["frames"] == 200 and st["crc_errors"] == 0 and st["state"] == "open"
    r.stop()
    r.join(2.0)
    rec.close()
    records = list(RecordingReader(tmp_path))
    assert b"".join(x.data for x in records) == b"".join(sent)
    assert all(x.port == "imu" for x in records)
    assert sorted(x.t_ns for x in records) == [x.t_ns for x in records]


def test_one_write_is_one_read(pty_pair, reader_factory):
    """A device's write (here 20 frames of ~40 bytes, 30 ms apart) reaches the parser in one
    read, not as its first byte and then the rest (twice the recorder records and parser calls);
    a reader woken late may join two writes, never split one."""
    master, path = pty_pair
    sink = Collect()
    r = reader_factory("imu", path, BridgeParser(), sink)
    assert wait_for(lambda: r.state == "open")
    writes = [b"".join(encode_frame(0x12, 4 * i + k, 1000 * i, [i, k, 3]) for k in range(4)) for i in range(20)]
    for w in writes:
        os.write(master, w)
        time.sleep(0.03)
    assert wait_for(lambda: len(sink.items) == 80)
    assert r.status()["bytes"] == sum(map(len, writes))
    assert r.counters["reads"] <= len(writes)


def test_write_and_on_open_hook(pty_pair, reader_factory):
    master, path = pty_pair
    r = reader_factory("gnss_a", path, BridgeParser(), Collect(),
                       on_open=lambda rd: rd.write(b"CFG-RATE\r\n"))
    assert wait_for(lambda: r.state == "open")
    got = b""
    end = time.monotonic() + WAIT_S
    while b"\n" not in got and time.monotonic() < end:
        if select.select([master], [], [], 0.1)[0]:
            got += os.read(master, 100)
    assert got == b"CFG-RATE\r\n"
    r.write(b"\x00\xff\x11\x13")
    assert wait_for(lambda: select.select([master], [], [], 0)[0] != [])
    assert os.read(master, 100) == b"\x00\xff\x11\x13"


def test_write_when_closed_raises(tmp_path, reader_factory):
    r = reader_factory("x", str(tmp_path / "absent"), BridgeParser(), Collect(), backoff_s=(0.01, 0.05))
    with pytest.raises(PortClosed):
        r.write(b"x")


def test_missing_port_is_retried_until_it_appears(tmp_path, reader_factory):
    link = tmp_path / "imu"
    sink = Collect()
    r = reader_factory("imu", str(link), BridgeParser(), sink, backoff_s=(0.01, 0.05))
    assert wait_for(lambda: r.counters["open_failures"] >= 2)
    assert r.state in ("backoff", "connecting") and "open" in r.last_error
    master, slave = os.openpty()
    try:
        tty.setraw(slave)
        os.symlink(os.ttyname(slave), link)
        assert wait_for(lambda: r.state == "open")
        os.write(master, encode_frame(0x10, 5, 5, [1]))
        assert wait_for(lambda: len(sink.items) == 1)
    finally:
        os.close(master)
        os.close(slave)


def test_vanishing_port_reconnects(tmp_path, reader_factory):
    link = tmp_path / "imu"
    sink = Collect()
    m1, s1 = os.openpty()
    tty.setraw(s1)
    os.symlink(os.ttyname(s1), link)
    r = reader_factory("imu", str(link), BridgeParser(), sink, backoff_s=(0.01, 0.05))
    assert wait_for(lambda: r.state == "open")
    os.write(m1, encode_frame(0x10, 1, 1, [1]))
    assert wait_for(lambda: len(sink.items) == 1)
    os.close(m1)                                   # the device goes away
    os.close(s1)
    link.unlink()
    assert wait_for(lambda: r.counters["disconnects"] == 1)
    assert r.state in ("backoff", "connecting")
    m2, s2 = os.openpty()                          # ... and comes back on another pts
    try:
        tty.setraw(s2)
        os.symlink(os.ttyname(s2), link)
        assert wait_for(lambda: r.state == "open" and r.counters["opens"] == 2)
        os.write(m2, encode_frame(0x10, 2, 2, [2]))
        assert wait_for(lambda: len(sink.items) == 2)
        assert [f.seq for f, _ in sink.items] == [1, 2]
    finally:
        os.close(m2)
        os.close(s2)


def test_loop_url_and_failing_sink(reader_factory):
    calls = []

    def sink(frame, t):
        calls.append(frame.seq)
        if frame.seq == 1:
            raise RuntimeError("consumer bug")

    r = reader_factory("loop", "loop://", BridgeParser(), sink)
    assert wait_for(lambda: r.state == "open")
    r.write(encode_frame(0x10, 1, 1, [1]) + b"junk" + encode_frame(0x10, 2, 2, [2]))
    assert wait_for(lambda: len(calls) == 2)
    assert calls == [1, 2]
    assert r.counters["sink_errors"] == 1 and r.status()["resyncs"] == 1


def test_failing_recorder_costs_no_frame_and_not_the_port(reader_factory):
    """A recorder that fails (disk full) is counted; the read still reaches the parser and
    the sink, and the port stays open (before the fix the read was lost and the port closed)."""
    class FullDisk:
        def write(self, port, t_ns, data):
            raise OSError(28, "No space left on device")

    got = Collect()
    r = reader_factory("loop", "loop://", BridgeParser(), got, recorder=FullDisk())
    assert wait_for(lambda: r.state == "open")
    r.write(encode_frame(0x10, 1, 1, [1]))
    assert wait_for(lambda: len(got.items) == 1)
    r.write(encode_frame(0x10, 2, 2, [2]))
    assert wait_for(lambda: len(got.items) == 2)
    assert [f.seq for f, _ in got.items] == [1, 2]
    st = r.status()
    assert st["recorder_errors"] == st["reads"] >= 2
    assert st["opens"] == 1 and st["disconnects"] == 0 and st["state"] == "open"
