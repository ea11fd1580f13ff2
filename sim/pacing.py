"""Real-time pacing of a source's events (``compass sim`` on ptys): every byte leaves at its time.

The source generates in blocks (``sim.world.BLOCK_S``); a block takes CPU time in which an
inline writer writes nothing, so the first bytes after each block used to leave late (with
10 s blocks by up to ~0.3 s, every 10 s). Here a *producer* runs the source's event generator
ahead of time into a bounded queue (chunks of at most :data:`CHUNK_EVENTS` events or
:data:`CHUNK_NS` of source time, at most :data:`QUEUE_CHUNKS` chunks: about 2 s ahead), and
the :class:`Pacer` (the caller's thread) sleeps until each event's time and delivers it. The
devices' replies to what the daemon writes, and the unplugging and re-plugging of ports, are
scheduled by the pacer at their own times, so the lookahead never delays them.

Two producers with one interface (``chunks()``, ``send_input(port, data, t_ns)``,
``replies()``, ``close()``):

* :class:`ProcessProducer` (the live runner): the generator in a child process (``spawn``:
  it loads the scenario file itself and inherits no pty), so its Python code never holds the
  writer's GIL (a generator *thread* made writes wait for the GIL: p99.9 25 ms, max 52 ms on
  a loaded machine, against 5 ms / 7 ms with nothing generating);
* :class:`ThreadProducer` (in-process use, tests): the generator in a thread.

The pacer measures its own pacing: the lateness of every delivered port event (truth rows
aside; delivery time minus the event's time, on the clock it sleeps on) in a histogram of
:data:`BIN_NS` bins (:class:`Lateness`), and how often it found the queue empty when the next
event was needed (``starved``). Clock and sleep are injected, so the schedule can be tested in
simulated time.
"""

from __future__ import annotations

import heapq
import multiprocessing
import queue
import threading
import time
import traceback
from typing import Callable, Iterable, Iterator

import numpy as np

from sim.source import TRUTH, SimEvent

CHUNK_EVENTS = 512
CHUNK_NS = 100_000_000
QUEUE_CHUNKS = 20
BIN_NS = 10_000                         # lateness histogram: 10 us bins ...
N_BINS = 200_000                        # ... up to 2 s (later: the last bin; the maximum is exact)
SPAN_NS = 10_000_000_000
END = "end"


class Lateness:
    """Histogram of delivery lateness (ns), with exact count and maximum, and the maximum per
    :data:`SPAN_NS` of event time since the first event (where in the run the tail is)."""

    def __init__(self):
        self.bins = np.zeros(N_BINS, np.int64)
        self.n = 0
        self.max_ns = 0
        self.t_first_ns: int | None = None
        self.span_max_ns: list[int] = []

    def add(self, late_ns: int, t_ns: int | None = None) -> None:
        late_ns = max(0, late_ns)
        self.bins[min(late_ns // BIN_NS, N_BINS - 1)] += 1
        self.n += 1
        if late_ns > self.max_ns:
            self.max_ns = late_ns
        if t_ns is not None:
            if self.t_first_ns is None:
                self.t_first_ns = t_ns
            k = (t_ns - self.t_first_ns) // SPAN_NS
            if k >= len(self.span_max_ns):
                self.span_max_ns += [0] * (k + 1 - len(self.span_max_ns))
            if late_ns > self.span_max_ns[k]:
                self.span_max_ns[k] = late_ns

    def quantile_ms(self, q: float) -> float:
        """Upper edge of the bin holding the q-quantile, ms (0 without samples)."""
        if self.n == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.bins), q * self.n))
        return min((k + 1) * BIN_NS, self.max_ns) * 1e-6

    def summary(self) -> dict:
        return {"writes": self.n, "late_p50_ms": self.quantile_ms(0.5), "late_p99_ms": self.quantile_ms(0.99),
                "late_p999_ms": self.quantile_ms(0.999), "late_max_ms": self.max_ns * 1e-6,
                "late_over_1ms": int(self.bins[1_000_000 // BIN_NS:].sum()),
                "late_over_5ms": int(self.bins[5_000_000 // BIN_NS:].sum()),
                "late_max_ms_per_10_s": [round(v * 1e-6, 2) for v in self.span_max_ns],
                "late_spans_from_ns": self.t_first_ns}


def _chunked(events: Iterable[SimEvent]) -> Iterator[list[SimEvent]]:
    """The events in chunks; on an error of the generator, the events before it first."""
    chunk: list[SimEvent] = []
    try:
        for ev in events:
            chunk.append(ev)
            if len(chunk) >= CHUNK_EVENTS or ev.t_ns - chunk[0].t_ns >= CHUNK_NS:
                yield chunk
                chunk = []
    except BaseException:
        if chunk:
            yield chunk
        raise
    if chunk:
        yield chunk


# ---- producers -------------------------------------------------------------------------------

class ThreadProducer:
    """``source.events(t0_ns, duration_s)`` generated in a thread of this process."""

    def __init__(self, source, t0_ns: int, duration_s: float | None = None):
        self.source = source
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_CHUNKS)
        self._closed = False
        self._thread = threading.Thread(target=self._run, args=(source.events(t0_ns, duration_s),),
                                        name="sim-generator", daemon=True)
        self._thread.start()

    def _run(self, events) -> None:
        try:
            for chunk in _chunked(events):
                if not self._put(chunk):
                    return
            self._put(END)
        except BaseException as e:              # handed to the pacer, which raises it
            self._put(e)

    def _put(self, item) -> bool:
        while not self._closed:
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def get(self, block: bool):
        return self._queue.get(block=block)

    def send_input(self, port: str, data: bytes, t_ns: int) -> list[SimEvent]:
        return self.source.on_input(port, data, t_ns) or []

    def replies(self) -> list[SimEvent]:
        return []

    def close(self) -> None:
        self._closed = True


def _child(load, path: str, duration_s: float | None, out_q, reply_q, in_q) -> None:
    """The generator process of :class:`ProcessProducer`."""
    try:
        src = load(path)
        prepare = getattr(src, "prepare", None)
        if prepare is not None:
            prepare()
        out_q.put("ready")
        t0_ns = in_q.get()

        def serve_inputs():
            while True:
                try:
                    port, data, t_ns = in_q.get_nowait()
                except queue.Empty:
                    return
                replies = src.on_input(port, data, t_ns) or []
                if replies:
                    reply_q.put(replies)

        for chunk in _chunked(src.events(t0_ns, duration_s)):
            while True:
                serve_inputs()
                try:
                    out_q.put(chunk, timeout=0.05)
                    break
                except queue.Full:
                    continue
        out_q.put(END)
        while True:                             # keep answering until the parent stops us
            port, data, t_ns = in_q.get()
            replies = src.on_input(port, data, t_ns) or []
            if replies:
                reply_q.put(replies)
    except (KeyboardInterrupt, BrokenPipeError, EOFError):
        pass
    except BaseException:
        out_q.put(RuntimeError("simulator generator process failed:\n" + traceback.format_exc()))


class ProcessProducer:
    """The source ``load(path)`` makes (``sim.cli.load_source`` and a scenario file), generated
    in a child process (module docstring). :meth:`start` spawns it and waits until its models
    are built; :meth:`begin` gives it the time origin."""

    def __init__(self, load: Callable, path: str, duration_s: float | None = None):
        ctx = multiprocessing.get_context("spawn")
        self._out, self._replies, self._in = ctx.Queue(QUEUE_CHUNKS), ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=_child, args=(load, path, duration_s, self._out, self._replies, self._in),
                                 name="sim-generator", daemon=True)

    def start(self) -> None:
        self._proc.start()
        first = self._out.get()
        if isinstance(first, BaseException):
            raise first

    def begin(self, t0_ns: int) -> None:
        self._in.put(t0_ns)

    def get(self, block: bool):
        return self._out.get(block=block)

    def send_input(self, port: str, data: bytes, t_ns: int) -> list[SimEvent]:
        self._in.put((port, data, t_ns))
        return []

    def replies(self) -> list[SimEvent]:
        out: list[SimEvent] = []
        while True:
            try:
                out += self._replies.get_nowait()
            except queue.Empty:
                return out

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=5.0)
        for q in (self._out, self._replies, self._in):
            q.cancel_join_thread()
            q.close()


# ---- the writer --------------------------------------------------------------------------------

class Pacer:
    """Delivers a producer's events at their times (module docstring).

    ``deliver(ev)`` writes one event; ``control(t_ns, action)`` is called at the times given to
    :meth:`schedule_control`; ``poll(now_ns)`` is called every ``poll_ns`` of event time and
    returns what the daemon wrote, ``[(port, data)]``, which goes to the devices.
    """

    def __init__(self, producer, clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        self.producer = producer
        self.clock, self.sleep = clock, sleep
        self.lateness = Lateness()
        self.starved = 0
        self._extra: list = []                  # heap of (t_ns, seq, kind, item)
        self._seq = 0

    def _source(self) -> Iterator[SimEvent]:
        while True:
            try:
                item = self.producer.get(block=False)
            except queue.Empty:
                self.starved += 1
                item = self.producer.get(block=True)
            if isinstance(item, str) and item == END:
                return
            if isinstance(item, BaseException):
                raise item
            yield from item

    def schedule(self, ev: SimEvent) -> None:
        """Deliver ``ev`` at its time, besides the producer's events."""
        heapq.heappush(self._extra, (ev.t_ns, self._seq, "event", ev))
        self._seq += 1

    def schedule_control(self, t_ns: int, action) -> None:
        heapq.heappush(self._extra, (t_ns, self._seq, "control", action))
        self._seq += 1

    def run(self, deliver: Callable[[SimEvent], None], control: Callable[[int, object], None] = lambda t, a: None,
            poll: Callable[[int], list] = lambda now: [], poll_ns: int = 100_000_000,
            should_stop: Callable[[], bool] = lambda: False) -> None:
        source = self._source()
        error: list[BaseException] = []

        def advance():
            try:
                return next(source, None)
            except BaseException as e:          # raised once the events before it are out
                error.append(e)
                return None

        nxt = advance()
        next_poll = nxt.t_ns if nxt is not None else 0
        try:
            while not should_stop():
                for ev in self.producer.replies():
                    self.schedule(ev)
                extra = self._extra[0] if self._extra else None
                if nxt is None and (extra is None or error):
                    break
                if extra is not None and (nxt is None or extra[0] < nxt.t_ns):
                    t_ns, _, kind, item = heapq.heappop(self._extra)
                else:
                    t_ns, kind, item = nxt.t_ns, "event", nxt
                    nxt = advance()
                wait_ns = t_ns - self.clock()
                if wait_ns > 0:
                    self.sleep(wait_ns * 1e-9)
                if should_stop():
                    break
                if kind == "control":
                    control(t_ns, item)
                    continue
                if item.port != TRUTH:
                    self.lateness.add(self.clock() - t_ns, t_ns)
                deliver(item)
                if t_ns >= next_poll:
                    next_poll = t_ns + poll_ns
                    for port, data in poll(t_ns):
                        for ev in self.producer.send_input(port, data, t_ns):
                            self.schedule(ev)
        finally:
            self.producer.close()
        if error:
            raise error[0]
