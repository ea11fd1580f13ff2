"""``compass bench imu``: parse and decode throughput of the IMU path, in frames per second.

A stream of the ``full`` set-up as the bridge sends it at 265 Hz (three gyro chip frames with
GYRO_OUT, TEMP_OUT, DIAG_STAT, one accelerometer frame with TEMP and, every 26th tick, a
magnetometer frame with STATUS: about 4.04 frames per tick) is encoded once, then timed:

* ``serial bridge parse`` -- :class:`drivers.imu.bridge.BridgeParser` over 4096-byte reads;
* ``serial bridge parse + decode`` -- the same, every frame through :class:`drivers.imu.ImuDecoder`
  into the three rings (clock fit, calibration, tick assembly): what a serial reader thread does;
* ``CAN parse + decode`` -- one 16-byte ``struct can_frame`` record per read through
  :class:`drivers.imu.can_bridge.CanBridgeParser` and the same decoder: what a CAN reader thread
  does after ``recv`` (python-can's own cost not included);
* ``decode only`` -- the decoder alone on already parsed frames;
* ``clock fit update`` -- :meth:`drivers.imu.clock.ImuClock.update` alone (updates per second).

Each value is the best of ``repeat`` runs (one thread); the bridge needs 265 * 4.04 = 1071
frames/s.
"""

from __future__ import annotations

import time

from core.frames import ACC_DTYPE, GYRO_DTYPE, MAG_DTYPE
from core.ring import Ring
from drivers.imu import can_bridge as cb
from drivers.imu.bridge import BridgeParser
from drivers.imu.decoder import ImuDecoder, ImuEncoder, to_bridge_bytes
from drivers.imu.clock import ImuClock

RATE_HZ = 265.0
READ_SIZE = 4096


def _frames(n_ticks: int):
    enc = ImuEncoder("full")
    frames = []
    for k in range(n_ticks):
        t_us = round(k * 1e6 / RATE_HZ)
        frames += enc.gyro_frames(t_us, (0.01 * (k % 7), -0.02, 0.3), temp_c=30.0)
        frames.append(enc.acc_frame(t_us, (0.1, -0.2, -9.8)))
        if k % 26 == 0:
            frames.append(enc.mag_frame(t_us, (20.0, 1.0, 45.0)))
    return frames


def _decoder():
    return ImuDecoder("full", gyro_ring=Ring(8192, GYRO_DTYPE), acc_ring=Ring(8192, ACC_DTYPE),
                      mag_ring=Ring(8192, MAG_DTYPE))


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(quick: bool = False) -> list[dict]:
    n_ticks = 500 if quick else 5000
    repeat = 2 if quick else 5
    frames = _frames(n_ticks)
    n = len(frames)
    data = to_bridge_bytes(frames)
    chunks = [data[i:i + READ_SIZE] for i in range(0, len(data), READ_SIZE)]
    t_rx = [10**12 + int(i * READ_SIZE / len(data) * n_ticks / RATE_HZ * 1e9) for i in range(len(chunks))]
    records = [cb.message_record(cb.encode_message(f)) for f in frames]
    rec_rx = [10**12 + int(f.t_us * 1000) + 200_000 for f in frames]
    parsed = BridgeParser().feed(data)

    def parse():
        p = BridgeParser()
        for c, t in zip(chunks, t_rx):
            p.feed(c, t)

    def parse_decode():
        p, d = BridgeParser(), _decoder()
        for c, t in zip(chunks, t_rx):
            for f in p.feed(c, t):
                d.feed(f, t)

    def can_decode():
        p, d = cb.CanBridgeParser(), _decoder()
        for r, t in zip(records, rec_rx):
            for f in p.feed(r, t):
                d.feed(f, t)

    def decode():
        d = _decoder()
        for f, t in zip(parsed, rec_rx):
            d.feed(f, t)

    def clock():
        c = ImuClock()
        for f, t in zip(frames, rec_rx):
            c.update(f.t_us, t)

    rows = []
    for name, fn in (("serial bridge parse", parse), ("serial bridge parse + decode", parse_decode),
                     ("CAN parse + decode", can_decode), ("decode only", decode)):
        fn()                                            # warm-up
        dt = _best(fn, repeat)
        rows.append({"name": name, "value": n / dt, "unit": "frames/s", "n": n,
                     "x_realtime": round(n / dt / (RATE_HZ * n / n_ticks), 1)})
    clock()
    dt = _best(clock, repeat)
    rows.append({"name": "clock fit update", "value": n / dt, "unit": "updates/s", "n": n})
    return rows
