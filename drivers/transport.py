"""Serial transport: one reader thread per port.

The thread opens its port with ``serial.serial_for_url`` (a device path, ``/dev/pts/N``,
``loop://`` ...), reads in chunks, stamps each read with the injected monotonic clock, appends
the bytes to the recorder, feeds the port's parser and hands every frame to the sink
``sink(frame, t_rx_ns)``. A port that cannot be opened or that fails while open is closed and
retried with exponential back-off; the thread never dies of it, and ``state`` tells which of
``connecting``, ``open``, ``backoff`` or ``stopped`` it is in. Errors of the recorder, the
parser, the sink or the optional ``on_open(reader)`` hook (a receiver's configuration routine,
which may call :meth:`SerialReader.write`) are counted and logged, never fatal, and cost no
frame. :class:`PortReader` is the part the CAN reader (``drivers.imu.can_bridge``) shares.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import serial

from drivers.parser import FrameParser

log = logging.getLogger(__name__)

Sink = Callable[[Any, int], None]


class PortClosed(ConnectionError):
    """Writing to a port that is not open."""


class PortReader(threading.Thread):
    """What every port's reader thread does, whatever the port (serial here, CAN in
    :class:`drivers.imu.can_bridge.CanReader`): open with exponential back-off, read until the port
    fails or :meth:`stop`, and hand every read to :meth:`_deliver`.

    A subclass provides ``_open() -> handle``, ``_read(handle) -> bytes`` (empty on timeout)
    and ``_close(handle)``, and may override ``_opened(handle)``.
    """

    def __init__(self, name: str, url: str, parser: FrameParser, sink: Sink, *, recorder=None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 backoff_s: tuple[float, float] = (0.1, 2.0)):
        super().__init__(name=f"reader-{name}", daemon=True)
        self.port_name = name
        self.url = url
        self.parser = parser
        self.sink = sink
        self.recorder = recorder
        self.clock = clock
        self.backoff_min_s, self.backoff_max_s = backoff_s
        self._stop_event = threading.Event()
        self.state = "connecting"
        self.last_error = ""
        self.counters = {"opens": 0, "open_failures": 0, "disconnects": 0, "reads": 0,
                         "sink_errors": 0, "parser_errors": 0, "recorder_errors": 0}

    # ---- the port (subclasses) ------------------------------------------------------------
    def _open(self) -> Any:
        raise NotImplementedError

    def _read(self, handle) -> bytes:
        raise NotImplementedError

    def _close(self, handle) -> None:
        raise NotImplementedError

    def _opened(self, handle) -> None:
        """Called once per successful open, before the first read."""

    # ---- control --------------------------------------------------------------------------
    def stop(self) -> None:
        self._stop_event.set()

    def status(self) -> dict:
        return {"state": self.state, "url": self.url, "last_error": self.last_error,
                **self.counters, **self.parser.counters}

    # ---- thread ---------------------------------------------------------------------------
    def run(self) -> None:
        backoff = self.backoff_min_s
        while not self._stop_event.is_set():
            self.state = "connecting"
            try:
                handle = self._open()
            except Exception as e:  # missing device, permissions, bad URL, no AF_CAN: retry later
                self._lost(f"open: {e}")           # the state first: whoever sees the count sees it
                self.counters["open_failures"] += 1
                self._stop_event.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)
                continue
            self.counters["opens"] += 1
            self.state = "open"
            self.last_error = ""
            log.info("%s: opened %s", self.port_name, self.url)
            try:
                self._opened(handle)
                self._read_loop(handle)
                backoff = self.backoff_min_s
            except Exception as e:  # the device vanished or failed: close and retry
                self._lost(f"read: {e}")
                self.counters["disconnects"] += 1
            finally:
                try:
                    self._close(handle)
                except Exception:   # closing a vanished device may fail; it is gone either way
                    pass
            if not self._stop_event.is_set():
                self._stop_event.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)
        self.state = "stopped"

    def _lost(self, msg: str) -> None:
        if msg != self.last_error:
            log.warning("%s (%s): %s", self.port_name, self.url, msg)
        self.last_error = msg
        self.state = "backoff"

    def _read_loop(self, handle) -> None:
        stop = self._stop_event
        while not stop.is_set():
            data = self._read(handle)
            if data:
                self._deliver(data, self.clock())

    def _deliver(self, data: bytes, t_rx_ns: int) -> None:
        """One read: to the recorder, the parser and, frame by frame, the sink. A failing
        recorder (disk full), parser or sink is counted and logged; it never costs the frames
        of this read nor the port."""
        c = self.counters
        c["reads"] += 1
        if self.recorder is not None:
            try:
                self.recorder.write(self.port_name, t_rx_ns, data)
            except Exception:
                c["recorder_errors"] += 1
                if c["recorder_errors"] <= 10:
                    log.exception("%s: recorder failed", self.port_name)
        try:
            frames = self.parser.feed(data, t_rx_ns)
        except Exception:
            c["parser_errors"] += 1
            log.exception("%s: parser raised (a parser bug)", self.port_name)
            return
        for frame in frames:
            try:
                self.sink(frame, t_rx_ns)
            except Exception:
                c["sink_errors"] += 1
                if c["sink_errors"] <= 10:
                    log.exception("%s: sink failed", self.port_name)


class SerialReader(PortReader):
    def __init__(self, name: str, url: str, parser: FrameParser, sink: Sink, *,
                 baudrate: int = 115200, recorder=None,
                 on_open: Callable[["SerialReader"], None] | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 read_size: int = 4096, timeout_s: float = 0.05,
                 backoff_s: tuple[float, float] = (0.1, 2.0),
                 open_port: Callable[..., Any] = serial.serial_for_url):
        super().__init__(name, url, parser, sink, recorder=recorder, clock=clock, backoff_s=backoff_s)
        self.baudrate = baudrate
        self.on_open = on_open
        self.read_size = read_size
        self.timeout_s = timeout_s
        self._open_port = open_port
        self._write_lock = threading.Lock()
        self._ser = None
        self.counters["hook_errors"] = 0

    # ---- control --------------------------------------------------------------------------
    def stop(self) -> None:
        super().stop()
        ser = self._ser
        if ser is not None and hasattr(ser, "cancel_read"):
            try:
                ser.cancel_read()
            except Exception:       # the port may be half-closed already; stopping anyway
                pass

    def write(self, data: bytes) -> int:
        """Send bytes to the device (from any thread); raises :class:`PortClosed` if not open."""
        ser = self._ser
        if ser is None:
            raise PortClosed(f"{self.port_name}: port not open")
        with self._write_lock:
            try:
                n = ser.write(data)
                ser.flush()
            except (serial.SerialException, OSError) as e:
                raise PortClosed(f"{self.port_name}: {e}") from e
        return n

    # ---- the port -------------------------------------------------------------------------
    def _open(self):
        return self._open_port(self.url, baudrate=self.baudrate, timeout=self.timeout_s)

    def _opened(self, ser) -> None:
        self._ser = ser
        if self.on_open is not None:
            try:
                self.on_open(self)
            except Exception as e:
                self.counters["hook_errors"] += 1
                log.exception("%s: on_open hook failed", self.port_name)
                self.last_error = f"on_open: {e}"

    def _read(self, ser) -> bytes:
        data = ser.read(min(max(ser.in_waiting, 1), self.read_size))
        if len(data) == 1:
            # woke on the first byte of a device's write: the rest is there already, and one read
            # of it halves the deliveries (recorder record, parser call) per write
            n = ser.in_waiting
            if n:
                data += ser.read(min(n, self.read_size - 1))
        return data

    def _close(self, ser) -> None:
        self._ser = None
        ser.close()
