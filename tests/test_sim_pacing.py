"""The live runner's schedule (sim/pacing.py): every event is delivered at its time, in order,
with the devices' replies and the unplugging of ports at their own times, judged in simulated
time (an injected clock that only the pacer's sleeps move); and `compass sim` on ptys: a
``port_unplugged`` fault makes the pty vanish under an open reader (EOF/EIO), removes the link,
and a new pty appears at the same link when it ends."""

from __future__ import annotations

import errno
import os
import select
import time

import numpy as np

from procs import sigterm, wait_ready
from sim.pacing import BIN_NS, Lateness, Pacer, ThreadProducer
from sim.source import TRUTH, SimEvent


class FakeClock:
    def __init__(self, t_ns: int = 0):
        self.t_ns = t_ns
        self.sleeps = 0

    def __call__(self) -> int:
        return self.t_ns

    def sleep(self, s: float) -> None:
        self.sleeps += 1
        self.t_ns += int(round(s * 1e9))


class ListSource:
    """A source of fixed events; answers "PING" on a port with "PONG" 20 ms later."""

    def __init__(self, evs):
        self.evs = evs
        self.inputs = []

    def events(self, t0_ns, duration_s=None):
        return iter(self.evs)

    def on_input(self, port, data, t_ns=None):
        self.inputs.append((port, data, t_ns))
        return [SimEvent(t_ns + 20_000_000, port, b"PONG")] if data == b"PING" else []


def _run(evs, controls=(), inputs=None):
    clock = FakeClock(evs[0].t_ns - 5_000_000)
    src = ListSource(evs)
    pacer = Pacer(ThreadProducer(src, 0), clock, clock.sleep)
    for t_ns, action in controls:
        pacer.schedule_control(t_ns, action)
    got = []
    pending = dict(inputs or {})

    def poll(now_ns):
        return [pending.pop(t)] if (t := next((t for t in pending if t <= now_ns), None)) is not None else []

    pacer.run(lambda ev: got.append((clock(), ev)), lambda t, a: got.append((clock(), a)), poll, poll_ns=1)
    return got, pacer, src


def test_every_event_is_delivered_at_its_time_in_order():
    rng = np.random.default_rng(1)
    times = np.cumsum(rng.integers(0, 5_000_000, 3000)) + 10 ** 12
    evs = [SimEvent(int(t), ("imu", "gnss_a", TRUTH)[i % 3], bytes([i % 256])) for i, t in enumerate(times)]
    got, pacer, _ = _run(evs)
    assert [ev for _, ev in got] == evs
    assert all(t == ev.t_ns for t, ev in got)                       # never early, never late
    assert pacer.lateness.n == 2000 and pacer.lateness.max_ns == 0  # truth rows are not counted
    assert pacer.lateness.summary()["late_p999_ms"] == 0.0


def test_replies_and_unplugging_come_at_their_own_times_between_the_events():
    evs = [SimEvent(10 ** 12 + k * 4_000_000, "imu", b"x") for k in range(100)]
    t_in = evs[10].t_ns
    controls = [(evs[20].t_ns + 1_000_000, ("unplug", "imu")), (evs[30].t_ns + 1_000_000, ("replug", "imu"))]
    got, _, src = _run(evs, controls, inputs={t_in: ("gnss_a", b"PING")})
    assert src.inputs == [("gnss_a", b"PING", t_in)]
    order = [(t, (ev.port, ev.data) if isinstance(ev, SimEvent) else ev) for t, ev in got]
    assert (t_in + 20_000_000, ("gnss_a", b"PONG")) in order
    assert (evs[20].t_ns + 1_000_000, ("unplug", "imu")) in order
    assert (evs[30].t_ns + 1_000_000, ("replug", "imu")) in order
    assert [t for t, _ in order] == sorted(t for t, _ in order)
    assert len(order) == 100 + 1 + 2


def test_an_error_in_the_generator_reaches_the_writer():
    def broken(t0_ns, duration_s=None):
        yield SimEvent(0, "imu", b"x")
        raise RuntimeError("model failed")

    src = ListSource([])
    src.events = broken
    clock = FakeClock()
    pacer = Pacer(ThreadProducer(src, 0), clock, clock.sleep)
    got = []
    try:
        pacer.run(got.append)
    except RuntimeError as e:
        assert "model failed" in str(e)
    else:
        raise AssertionError("no error")
    assert [ev.data for ev in got] == [b"x"]


def test_the_lateness_histogram_quantiles():
    late = Lateness()
    for v in range(1, 1001):
        late.add(v * 1_000)                                         # 1 us .. 1 ms
    late.add(250_000_000)
    s = late.summary()
    assert s["writes"] == 1001 and s["late_max_ms"] == 250.0
    assert abs(s["late_p50_ms"] - 0.5) <= BIN_NS * 1e-6 + 1e-9 and s["late_over_5ms"] == 1
    assert s["late_p99_ms"] <= 1.0 + BIN_NS * 1e-6
    assert s["late_max_ms_per_10_s"] == []                         # no event times given


def test_the_lateness_maximum_per_10_s_of_event_time():
    late = Lateness()
    t0 = 5_000_000_000
    for k, late_ms in ((0, 1.0), (3, 7.0), (9, 2.0), (10, 0.5), (31, 40.0), (39, 3.0)):   # event time, s
        late.add(round(late_ms * 1e6), t0 + k * 1_000_000_000)
    late.add(-1_000, t0 + 12_000_000_000)                           # early: counted as 0
    assert late.summary()["late_max_ms_per_10_s"] == [7.0, 0.5, 0.0, 40.0]
    assert late.summary()["late_spans_from_ns"] == t0


def _read_until_gone(fd: int, timeout_s: float) -> tuple[int, str]:
    """Read the pty slave until the device vanishes: (bytes read, how it ended)."""
    n = 0
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        r, _, x = select.select([fd], [], [fd], 0.2)
        if not r and not x:
            continue
        try:
            data = os.read(fd, 65536)
        except OSError as e:
            return n, errno.errorcode[e.errno]
        if not data:
            return n, "EOF"
        n += len(data)
    return n, "timeout"


def test_an_unplugged_pty_vanishes_under_its_reader_and_comes_back_at_the_same_link(tmp_path, compass):
    link = tmp_path / "imu"
    scen = tmp_path / "s.toml"
    scen.write_text(f'source = "world"\n[scenario]\nduration_s = 0.0\n[ports]\nimu = "{link}"\n'
                    f'gnss_a = "{tmp_path / "a"}"\ngnss_b = "{tmp_path / "b"}"\n'
                    '[[faults]]\nkind = "port_unplugged"\ntarget = "imu"\nt_start_s = 2.0\nt_end_s = 4.0\n')
    sim = compass("sim", "--scenario", scen, "--truth", tmp_path / "truth.jsonl",
                  "--pacing-json", tmp_path / "pacing.json")
    wait_ready(sim)
    fd = os.open(link, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        n, how = _read_until_gone(fd, 30.0)
        gone = not os.path.lexists(link)
    finally:
        os.close(fd)
    assert n > 100 * 13 and how in ("EIO", "EOF") and gone, (n, how)
    deadline = time.monotonic() + 30.0
    while not os.path.lexists(link) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert os.path.lexists(link) and os.readlink(link).startswith("/dev/pts/")
    fd = os.open(link, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        got = b""
        deadline = time.monotonic() + 30.0
        while len(got) < 1000 and time.monotonic() < deadline:
            if select.select([fd], [], [], 0.2)[0]:
                got += os.read(fd, 65536)
    finally:
        os.close(fd)
    assert got.count(b"\xa5\x5a\x01") > 20                           # bridge frames again
    assert sigterm(sim) == [0]
    err = sim.stderr.read()
    assert "sim imu: unplugged" in err and "sim imu: plugged in again at /dev/pts/" in err
    assert "sim pacing: writes" in err
    assert (tmp_path / "pacing.json").read_text().startswith('{"writes": ')
