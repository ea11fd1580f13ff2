"""The faults that act on the bytes of a port (``sim/faults.py``), applied to a source's event
stream after the devices made it, so the same code serves the live ptys and ``--record``.

:meth:`ByteFaults.apply` merges into the stream, in time order:

* a truth row (``sim/truth.py``, type ``fault``) at the start and at the end of every fault, of
  every kind; the end row carries the fault's ``effects`` counters;
* ``port_unplugged``, ``port_silent``, and the first ``boot_s`` of ``receiver_reset``: every event
  of the port in the interval is dropped (device bytes, receiver replies, injected bytes);
* ``garbage_burst``: chunks of uniform random bytes every :data:`CHUNK_S`, as many as
  ``rate_bytes_per_s`` gives up to the chunk's time;
* ``false_header``: a header with an implausible length and nothing after it: on a u-blox port
  ``B5 62 class id len_lo len_hi``; on the IMU bridge ``A5 5A 01 sensor_id seq(2) t_us(4) n``
  with n > 16 words;
* ``corrupt_frames``: each frame of the port is, with probability ``fraction``, re-encoded with
  nonsense content and a valid checksum/CRC. IMU bridge (one of, at random): a sensor id no
  chip has (0x40..0xFF), random register words (out-of-range rates, ND/EA bits at random), a
  word count other than the frame had (0..16, random words). u-blox: RXM-RAWX with absurd
  pseudoranges (NaN, infinite, -1e8 .. 1e10 m), with satellite and system ids that do not exist,
  with nonsense carrier phase, lock time and C/N0, or with a time of week beyond a week and
  week 65535; NAV-PVT with latitude beyond 90 deg, longitude beyond 180 deg, a height of
  +-1000 km and 255 satellites; RXM-SFRBX and AID-EPH with random data words (parity fails);
  other messages (ACK) pass unchanged.

Every random choice draws from the fault's own stream (``fault.<index>``), in stream order, so
the result is the same on every run of the same file.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import struct
from typing import Callable, Iterable, Iterator

import numpy as np

from drivers.gnss.ubx.codec import decode_nav_pvt, decode_rawx, encode_nav_pvt, encode_rawx
from drivers.gnss.ubx.framing import SYNC as UBX_SYNC, UbxFramer, encode_frame as encode_ubx
from drivers.gnss.ubx.messages import (CLS_AID, CLS_NAV, CLS_RXM, ID_AID_EPH, ID_NAV_PVT, ID_RXM_RAWX,
                                       ID_RXM_SFRBX, SFRBX_HEAD_STRUCT)
from drivers.imu.bridge import MAX_WORDS, SYNC as BRIDGE_SYNC, VERSION as BRIDGE_VERSION, BridgeParser, encode_frame
from sim import truth as truth_rows
from sim.faults import Fault
from sim.gnss import stream
from sim.source import TRUTH, SimEvent

CHUNK_S = 0.01                      # garbage bursts: one chunk of bytes every 10 ms
DROP_KINDS = ("port_unplugged", "port_silent")
_BRIDGE_HEAD = struct.Struct("<2sBBHIB")
_UBX_HEAD = struct.Struct("<2sBBH")
# scheduling priority at equal times: fault rows, then the device's bytes, then injected bytes
_ROW, _DEVICE, _INJECTED = 0, 1, 2


class ByteFaults:
    """The byte-level faults of a scenario for one run starting at host time ``t0_ns``.
    ``yaw_rad_at(t_s)`` is the true yaw for the fault rows."""

    def __init__(self, faults: Iterable[Fault], seed: int, t0_ns: int, yaw_rad_at: Callable[[float], float]):
        self.faults = tuple(faults)
        self.t0_ns = t0_ns
        self.yaw_rad_at = yaw_rad_at
        self.rngs = {i: stream(seed, f"fault.{i}") for i in range(len(self.faults))}
        self.effects: dict[int, dict[str, int]] = {i: {} for i in range(len(self.faults))}
        self.drops: list[tuple[int, int, str, int]] = []         # (start_ns, end_ns, port, fault index)
        self.corrupt: list[tuple[int, int, str, int]] = []
        for i, f in enumerate(self.faults):
            if f.kind in DROP_KINDS:
                self.drops.append((self._ns(f.t_start_s), self._ns(f.t_end_s), f.target, i))
            elif f.kind == "receiver_reset" and f.options.boot_s > 0.0:
                self.drops.append((self._ns(f.t_start_s), self._ns(f.t_start_s + f.options.boot_s), f.target, i))
            elif f.kind == "corrupt_frames":
                self.corrupt.append((self._ns(f.t_start_s), self._ns(f.t_end_s), f.target, i))

    def _ns(self, t_s: float) -> int:
        return self.t0_ns + int(round(t_s * 1e9))

    def _count(self, i: int, key: str, n: int = 1) -> None:
        e = self.effects[i]
        e[key] = e.get(key, 0) + n

    # ---- queries (the runner's replies, the live unplugging) ----
    def blocked(self, port: str, t_ns: int) -> int | None:
        """The index of the fault that keeps ``port`` from sending at ``t_ns``, or None."""
        for start, end, p, i in self.drops:
            if p == port and start <= t_ns < end:
                return i
        return None

    def unplugged(self) -> list[tuple[str, float, float]]:
        """(port, t_start_s, t_end_s) of every ``port_unplugged`` fault."""
        return [(f.target, f.t_start_s, f.t_end_s) for f in self.faults if f.kind == "port_unplugged"]

    # ---- the stream ----
    def apply(self, events: Iterable[SimEvent]) -> Iterator[SimEvent]:
        if not self.faults:
            yield from events
            return
        streams = [self._rows(), ((ev.t_ns, _DEVICE, ev) for ev in events)]
        for i, f in enumerate(self.faults):
            if f.kind == "garbage_burst":
                streams.append(self._garbage(i, f))
            elif f.kind == "false_header":
                streams.append(self._headers(i, f))
        for t_ns, prio, item in heapq.merge(*streams, key=lambda x: (x[0], x[1])):
            if prio == _ROW:
                i, event = item
                effects = self.effects[i] if event == "end" else None
                f = self.faults[i]
                yield SimEvent(t_ns, TRUTH, truth_rows.encode_row(truth_rows.fault_row(
                    t_ns, self.yaw_rad_at(f.t_start_s if event == "start" else f.t_end_s), i, f, event, effects)))
                continue
            ev = item
            if ev.port == TRUTH:
                yield ev
                continue
            i = self.blocked(ev.port, t_ns)
            if i is not None:
                self._count(i, "events_dropped")
                self._count(i, "bytes_dropped", len(ev.data))
                continue
            if prio == _DEVICE:
                for start, end, p, j in self.corrupt:
                    if p == ev.port and start <= t_ns < end:
                        ev = SimEvent(ev.t_ns, ev.port, self._corrupt(j, ev.port, ev.data))
                        break
            yield ev

    def _rows(self):
        rows = []
        for i, f in enumerate(self.faults):
            rows.append((self._ns(f.t_start_s), _ROW, (i, "start")))
            rows.append((self._ns(f.t_end_s), _ROW, (i, "end")))
        rows.sort(key=lambda r: (r[0], r[2][1] == "start", r[2][0]))      # an end before a start at the same time
        yield from rows

    def _garbage(self, i: int, f: Fault):
        rng, rate = self.rngs[i], f.options.rate_bytes_per_s
        n_chunks = int(math.ceil(f.duration_s / CHUNK_S - 1e-9))
        sent = 0
        for j in range(n_chunks):
            due = int(math.floor(rate * min((j + 1) * CHUNK_S, f.duration_s) + 1e-9))
            n = due - sent
            if n <= 0:
                continue
            sent = due
            self._count(i, "bytes_injected", n)
            yield (self._ns(f.t_start_s + j * CHUNK_S), _INJECTED,
                   SimEvent(self._ns(f.t_start_s + j * CHUNK_S), f.target, rng.integers(0, 256, n, dtype=np.uint8).tobytes()))

    def _headers(self, i: int, f: Fault):
        o = f.options
        if f.target == "imu":
            head = _BRIDGE_HEAD.pack(BRIDGE_SYNC, BRIDGE_VERSION, o.sensor_id, 0, 0, o.words)
        else:
            head = _UBX_HEAD.pack(UBX_SYNC, o.ubx_class, o.ubx_id, o.payload_bytes)
        k = 0
        while True:
            t_s = f.t_start_s + k * o.period_s
            if t_s >= f.t_end_s or (k > 0 and o.period_s == 0.0):
                break
            self._count(i, "headers_injected")
            yield (self._ns(t_s), _INJECTED, SimEvent(self._ns(t_s), f.target, head))
            k += 1

    # ---- corruption ----
    def _corrupt(self, i: int, port: str, data: bytes) -> bytes:
        rng, fraction = self.rngs[i], self.faults[i].options.fraction
        if port == "imu":
            frames = BridgeParser().feed(data)
            out = []
            for fr in frames:
                if rng.random() < fraction:
                    self._count(i, "frames_corrupted")
                    out.append(_corrupt_bridge(rng, fr))
                else:
                    out.append(encode_frame(fr.sensor_id, fr.seq, fr.t_us, fr.words))
            return b"".join(out)
        out = []
        for cls, mid, payload in UbxFramer().feed(data):
            if rng.random() < fraction:
                new = _corrupt_ubx(rng, cls, mid, payload)
                if new is not None:
                    self._count(i, "frames_corrupted")
                    out.append(new)
                    continue
            out.append(encode_ubx(cls, mid, payload))
        return b"".join(out)


def _corrupt_bridge(rng: np.random.Generator, fr) -> bytes:
    variant = int(rng.integers(0, 3))
    sid, words = fr.sensor_id, fr.words
    if variant == 0:                                       # a sensor id no chip has
        sid = int(rng.integers(0x40, 0x100))
    elif variant == 1:                                     # random register words
        words = tuple(int(w) for w in rng.integers(0, 0x10000, len(words)))
    else:                                                  # another word count
        n = int(rng.integers(0, MAX_WORDS))
        n = n if n < len(words) else n + 1
        words = tuple(int(w) for w in rng.integers(0, 0x10000, n))
    return encode_frame(sid, fr.seq, fr.t_us, words)


def _absurd_range_m(rng: np.random.Generator) -> float:
    pick = int(rng.integers(0, 4))
    return (math.nan, math.inf, -math.inf)[pick] if pick < 3 else float(rng.uniform(-1e8, 1e10))


def _corrupt_ubx(rng: np.random.Generator, cls: int, mid: int, payload: bytes) -> bytes | None:
    if (cls, mid) == (CLS_RXM, ID_RXM_RAWX):
        r = decode_rawx(payload)
        variant = int(rng.integers(0, 4))
        if variant == 0:
            meas = tuple(dataclasses.replace(m, pr_m=_absurd_range_m(rng)) for m in r.meas)
        elif variant == 1:
            meas = tuple(dataclasses.replace(m, sv_id=int(rng.integers(0, 256)), gnss_id=int(rng.integers(7, 256)))
                         for m in r.meas)
        elif variant == 2:
            meas = tuple(dataclasses.replace(m, cp_cyc=float(rng.uniform(-1e12, 1e12)),
                                             locktime_ms=int(rng.integers(0, 0x10000)), cno_dbhz=255)
                         for m in r.meas)
        else:
            return encode_rawx(dataclasses.replace(r, rcv_tow_s=float(rng.uniform(604800.0, 1e7)), week=0xFFFF))
        return encode_rawx(dataclasses.replace(r, meas=meas))
    if (cls, mid) == (CLS_NAV, ID_NAV_PVT):
        r = decode_nav_pvt(payload)
        sign = 1 if rng.random() < 0.5 else -1
        return encode_nav_pvt(dataclasses.replace(
            r, lat_1e7deg=sign * int(rng.integers(900_000_001, 2 ** 31 - 1)),
            lon_1e7deg=-sign * int(rng.integers(1_800_000_001, 2 ** 31 - 1)),
            height_mm=sign * 10 ** 12 // 1000, hmsl_mm=sign * 10 ** 9, num_sv=255))
    if (cls, mid) in ((CLS_RXM, ID_RXM_SFRBX), (CLS_AID, ID_AID_EPH)):
        head = SFRBX_HEAD_STRUCT.size                      # SFRBX and AID-EPH: 8 bytes before the words
        if len(payload) <= head:
            return None
        words = rng.integers(0, 256, len(payload) - head, dtype=np.uint8).tobytes()
        return encode_ubx(cls, mid, bytes(payload[:head]) + words)
    return None
