"""NMEA 0183 heading output: sentence formatting (pure functions) and a serial writer thread.

The attitude loop calls :meth:`NmeaWriter.publish` once per published attitude payload. The
writer keeps ``rate_hz`` by the payloads' sample times (``t_mono_ns``), formats the configured
sentences and hands the bytes to its own thread through a short queue, so a slow, full or
vanished output port never stalls the 265 Hz loop (docs/nmea.md).

Sentences (``$`` + talker + type, fields, ``*hh`` = XOR of the characters between ``$`` and
``*`` as two upper-case hex digits, CR LF; at most 82 characters in all):

* ``$--HDT,x.x,T``: true heading. Not sent without a valid heading (HDT has no status field).
* ``$--THS,x.x,a``: true heading and mode, ``A`` (GNSS fixed heading), ``E`` (estimated: the
  inertial filter coasting on gyro or magnetometer), ``S`` (simulator, when configured) or
  ``V`` (not valid: heading field empty).
* ``$--ROT,x.x,A``: rate of turn in deg/min, negative when the bow turns to port, from the
  payload's ``yaw_rate_dps``; ``$--ROT,,V`` when that is not a finite number; not sent when the
  payload has no rate (the field absent or null).
* ``$PSAT,HPR,time,heading,pitch,roll,type``: Hemisphere GNSS proprietary heading/pitch/roll,
  type ``N`` (GNSS) or ``G`` (gyro); unknown fields empty. Not sent without a valid heading.

Payload fields read (the attitude payload as on zenoh, docs/protocol.md): ``t_mono_ns``,
``yaw_deg``, ``source``, and if present and not null ``yaw_rate_dps``, ``pitch_deg``,
``roll_deg`` and ``utc`` (ISO 8601 UTC; its time of day for PSAT,HPR).
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import threading
from collections import deque
from typing import Any, Callable

import serial

from drivers.gnss.nmea_scan import checksum

log = logging.getLogger(__name__)

MAX_SENTENCE_LEN = 82                 # NMEA 0183: "$" to LF inclusive
SENTENCES = ("HDT", "THS", "ROT", "PSAT,HPR")
BAUDRATES = (4800, 9600, 19200, 38400, 57600, 115200)

# attitude output ``source`` -> THS mode indicator; any other source is not a valid heading
# (``gnss_float`` included: a float ambiguity heading on a 20 cm baseline can be far off, and
# HDT consumers have no status field to tell them).
SOURCE_MODE = {"gnss_fixed": "A", "inertial_mag": "E", "inertial_gyro": "E"}
HPR_TYPE = {"gnss_fixed": "N", "inertial_mag": "G", "inertial_gyro": "G"}

# Largest field values, for the worst-case sentence lengths of the baudrate budget.
_WORST = {"t_mono_ns": 0, "yaw_deg": 359.0, "source": "gnss_fixed", "yaw_rate_dps": -320.0,
          "pitch_deg": -90.0, "roll_deg": -180.0, "utc": "2024-12-31T23:59:59.999Z"}


# ---- formatting (pure) ----------------------------------------------------------------------

def sentence(body: str) -> bytes:
    """``$body*hh`` CR LF; ValueError if it would break the NMEA 0183 framing or length."""
    raw = body.encode("ascii")
    if any(c in raw for c in b"$*\r\n") or len(raw) + 6 > MAX_SENTENCE_LEN:
        raise ValueError(f"not an NMEA 0183 sentence body: {body!r}")
    return b"$%s*%02X\r\n" % (raw, checksum(raw))


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def fmt_heading(yaw_deg: float, decimals: int) -> str:
    """Heading in [0, 360) with ``decimals`` decimals: 359.995 at 2 decimals is "0.00"."""
    text = f"{yaw_deg % 360.0:.{decimals}f}"
    return f"{0.0:.{decimals}f}" if float(text) >= 360.0 else text


def fmt_signed(x: float, decimals: int) -> str:
    """A signed value, "" if not finite; never "-0.00"."""
    if not _finite(x):
        return ""
    text = f"{x:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def utc_time_of_day_s(utc) -> float | None:
    """Seconds of the UTC day of an ISO 8601 time (the payload's ``utc``); None if it is none."""
    if not isinstance(utc, str):
        return None
    try:
        t = _dt.datetime.fromisoformat(utc)
    except ValueError:
        return None
    return t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond * 1e-6


def fmt_utc(tod_s: float | None) -> str:
    """UTC time of day as hhmmss.ss, "" if unknown."""
    if not _finite(tod_s) or not 0.0 <= tod_s < 86400.0:
        return ""
    cs = min(int(round(tod_s * 100.0)), 8639999)
    h, rem = divmod(cs, 360000)
    m, rem = divmod(rem, 6000)
    return f"{h:02d}{m:02d}{rem // 100:02d}.{rem % 100:02d}"


def heading_mode(payload: dict, simulated: bool = False) -> str:
    """THS mode indicator of an attitude payload: A, E, S or V."""
    source = payload.get("source")
    mode = SOURCE_MODE.get(source) if isinstance(source, str) else None
    if mode is None or not _finite(payload.get("yaw_deg")):
        return "V"
    return "S" if simulated else mode


def hdt(talker: str, yaw_deg: float, decimals: int = 2) -> bytes:
    return sentence(f"{talker}HDT,{fmt_heading(yaw_deg, decimals)},T")


def ths(talker: str, yaw_deg: float, mode: str, decimals: int = 2) -> bytes:
    heading = "" if mode == "V" else fmt_heading(yaw_deg, decimals)
    return sentence(f"{talker}THS,{heading},{mode}")


def rot(talker: str, rate_dpm: float, decimals: int = 2) -> bytes:
    text = fmt_signed(rate_dpm, decimals)
    return sentence(f"{talker}ROT,{text},{'A' if text else 'V'}")


def psat_hpr(yaw_deg: float, pitch_deg: float, roll_deg: float, hpr_type: str,
             decimals: int = 2, utc_tod_s: float | None = None) -> bytes:
    return sentence(f"PSAT,HPR,{fmt_utc(utc_tod_s)},{fmt_heading(yaw_deg, decimals)},"
                    f"{fmt_signed(pitch_deg, decimals)},{fmt_signed(roll_deg, decimals)},{hpr_type}")


def encode(payload: dict, talker: str = "GP", sentences=("HDT", "THS"), decimals: int = 2,
           simulated: bool = False) -> list[bytes]:
    """The configured sentences for one attitude payload, in the configured order."""
    mode = heading_mode(payload, simulated)
    yaw = payload.get("yaw_deg")
    out = []
    for name in sentences:
        if name == "THS":
            out.append(ths(talker, yaw, mode, decimals))
        elif mode == "V" and name in ("HDT", "PSAT,HPR"):
            continue
        elif name == "HDT":
            out.append(hdt(talker, yaw, decimals))
        elif name == "ROT":
            rate = payload.get("yaw_rate_dps")
            if rate is not None:
                out.append(rot(talker, rate * 60.0 if _finite(rate) else math.nan, decimals))
        elif name == "PSAT,HPR":
            out.append(psat_hpr(yaw, payload.get("pitch_deg", math.nan), payload.get("roll_deg", math.nan),
                                HPR_TYPE[payload["source"]], decimals, utc_time_of_day_s(payload.get("utc"))))
        else:
            raise ValueError(f"unknown sentence {name!r}")
    return out


def max_cycle_bytes(sentences, decimals: int) -> int:
    """Bytes of one output cycle with the longest field values (for the baudrate budget)."""
    return sum(len(s) for s in encode(_WORST, "GP", sentences, decimals))


# ---- writer ---------------------------------------------------------------------------------

class RateGate:
    """Lets one sample per ``1 / rate_hz`` of sample time through and keeps the phase: 10 Hz
    from a 26.5 Hz input comes out as 10 Hz on average (intervals of 2 or 3 input steps), not as
    every third sample (8.8 Hz)."""

    def __init__(self, rate_hz: float):
        self.period_ns = int(round(1e9 / rate_hz))
        self._next_ns: int | None = None

    def due(self, t_ns: int) -> bool:
        nxt, period = self._next_ns, self.period_ns
        if nxt is not None and nxt - 2 * period <= t_ns < nxt:
            return False
        # on time: keep the phase; after a gap or a step back in time: restart from this sample
        self._next_ns = nxt + period if nxt is not None and nxt <= t_ns < nxt + period else t_ns + period
        return True


class NmeaWriter:
    """Rate-limited NMEA output to a pyserial URL, written from its own thread.

    :meth:`publish` (attitude loop thread) never touches the port: it appends one cycle's bytes
    to a queue of ``ceil(rate_hz / 2)`` cycles (about half a second of output) and returns. When the queue is
    full the oldest cycle is dropped and counted, so what reaches the port is fresh; while the
    port is not open, cycles are dropped and counted at once. The writer thread opens the port
    with ``serial.serial_for_url``, reopens it with back-off when it fails, and writes with a
    ``write_timeout``. It also drops a cycle when the port's own transmit buffer already holds
    more than ``max_backlog_s`` of bytes at the baudrate (a stuck flow control line), so the
    kernel buffer cannot turn into seconds of stale heading.
    """

    def __init__(self, cfg, *, open_port: Callable[..., Any] = serial.serial_for_url,
                 write_timeout_s: float = 0.5, backoff_s: tuple[float, float] = (0.1, 2.0),
                 max_backlog_s: float = 0.25):
        self.cfg = cfg
        self.url = cfg.port
        self._open_port = open_port
        self.write_timeout_s = write_timeout_s
        self.backoff_min_s, self.backoff_max_s = backoff_s
        self.gate = RateGate(cfg.rate_hz)
        self._max_backlog = max(int(max_backlog_s * cfg.baudrate / 10),        # 8N1: 10 bits a byte
                                2 * max_cycle_bytes(cfg.sentences, cfg.decimals))
        self._queue: deque = deque()
        self._queue_cycles = max(2, math.ceil(cfg.rate_hz / 2))
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._ser = None
        self._thread = threading.Thread(target=self._run, name="nmea-writer", daemon=True)
        self.state = "connecting"
        self.last_error = ""
        self.counters = {"cycles": 0, "sentences": 0, "bytes": 0, "dropped": 0, "write_timeouts": 0,
                         "port_full": 0, "rejected": 0, "errors": 0, "opens": 0, "open_failures": 0}

    # ---- attitude loop side -------------------------------------------------------------------
    def publish(self, payload: dict) -> None:
        """Offer one attitude payload; sends a cycle when ``1 / rate_hz`` of sample time has passed."""
        if not self.gate.due(int(payload["t_mono_ns"])):
            return
        cfg = self.cfg
        try:
            cycle = encode(payload, cfg.talker, cfg.sentences, cfg.decimals, cfg.simulated)
        except ValueError:          # a field too long for a sentence (absurd pitch or rate)
            with self._cond:
                self.counters["rejected"] += 1
            return
        if not cycle:
            return
        item = (b"".join(cycle), len(cycle))
        with self._cond:
            if self.state != "open":
                self.counters["dropped"] += item[1]
                return
            if len(self._queue) >= self._queue_cycles:
                self.counters["dropped"] += self._queue.popleft()[1]
            self._queue.append(item)
            self._cond.notify()

    def status(self) -> dict:
        with self._cond:
            return {"state": self.state, "url": self.url, "last_error": self.last_error,
                    "queued": len(self._queue), **self.counters}

    # ---- control --------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        ser = self._ser
        if ser is not None and hasattr(ser, "cancel_write"):
            try:
                ser.cancel_write()
            except Exception:       # the port may be half-closed already; stopping anyway
                pass

    def join(self, timeout: float | None = None) -> None:
        if self._thread.ident is not None:      # started
            self._thread.join(timeout)

    # ---- writer thread --------------------------------------------------------------------------
    def _run(self) -> None:
        backoff = self.backoff_min_s
        while not self._stop.is_set():
            self.state = "connecting"
            try:
                ser = self._open_port(self.url, baudrate=self.cfg.baudrate, timeout=0,
                                      write_timeout=self.write_timeout_s)
            except Exception as e:  # missing device, permissions, bad URL: retry later
                self._lost(f"open: {e}", "open_failures")
            else:
                self._ser = ser
                with self._cond:
                    self.counters["opens"] += 1
                    self.state, self.last_error = "open", ""
                log.info("nmea: opened %s", self.url)
                try:
                    self._write_loop(ser)
                    backoff = self.backoff_min_s
                except Exception as e:  # the device vanished or failed: close and retry
                    self._lost(f"write: {e}", "errors")
                finally:
                    self._ser = None
                    try:
                        ser.close()
                    except Exception:   # closing a vanished device may fail; it is gone either way
                        pass
            if not self._stop.is_set():
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.backoff_max_s)
        with self._cond:
            self._drop_queue()
            self.state = "stopped"

    def _drop_queue(self) -> None:
        self.counters["dropped"] += sum(n for _, n in self._queue)
        self._queue.clear()

    def _lost(self, msg: str, counter: str) -> None:
        if msg != self.last_error:
            log.warning("nmea (%s): %s", self.url, msg)
        with self._cond:
            self.counters[counter] += 1
            self.last_error, self.state = msg, "backoff"
            self._drop_queue()

    def _write_loop(self, ser) -> None:
        cond, counters = self._cond, self.counters
        while not self._stop.is_set():
            with cond:
                if not self._queue:
                    cond.wait(0.5)
                    continue
                data, n = self._queue.popleft()
            if self._backlog(ser) + len(data) > self._max_backlog:
                outcome = "port_full"
            else:
                try:
                    ser.write(data)
                    outcome = "cycles"
                except serial.SerialTimeoutException:
                    outcome = "write_timeouts"
            with cond:
                counters[outcome] += 1
                if outcome == "cycles":
                    counters["sentences"] += n
                    counters["bytes"] += len(data)
                else:
                    counters["dropped"] += n

    @staticmethod
    def _backlog(ser) -> int:
        try:
            return int(ser.out_waiting)
        except Exception:           # not every port type can tell
            return 0
