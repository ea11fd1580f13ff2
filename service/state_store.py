"""Persistent state of the daemon (magnetometer calibration, gyro bias) in the state directory.

One JSON file, ``<state.dir>/state.json``::

    {"format": "gnss-compass-state", "version": 1, "fingerprint": "<sha256 of the sensor setup>",
     "saved_unix_s": 1760000000.0, "payload": {"magcal": {...}, "gyro_bias_rps": [...]},
     "sha256": "<sha256 of the canonical JSON of everything above>"}

Writing is atomic: the new content goes to a temporary file in the same directory, which is
flushed and fsync'ed, then renamed over the old file (``os.replace``, atomic on POSIX), and the
directory is fsync'ed so that the rename itself survives a power cut. A writer killed at any
moment leaves either the old file or the new one, never a mixture; at worst a stray temporary
file, which :meth:`StateStore.load` removes.

Loading never raises for bad content: a missing file, bad JSON, a wrong format/version, a
checksum mismatch or a fingerprint of another sensor configuration give ``Loaded(payload=None,
reason=...)`` and a logged warning, and the daemon starts uncalibrated. So does a file that
passes all of that but whose content the estimator cannot take (``magcal`` null or a string:
its ``restore_persistent_state`` raises before it applies anything): ``invalid content (...)``.
The next save replaces an ignored file.

:class:`StatePersistence` is what the daemon runs: ``start()`` once before the loop (load and
hand the payload to the estimator), ``tick(now_s)`` from the loop (a save every ``period_s``),
``shutdown()`` after the loop stopped (a last save). The estimator provides
``persistent_state() -> dict`` and ``restore_persistent_state(dict) -> str`` (the fusion
delegates both to ``core.aiding_switch.AidingSwitch``); an estimator without them is left alone. The fingerprint
(:func:`sensor_fingerprint`) covers what makes a calibration belong to one installation: the
device id, the IMU set-up and transport, the GNSS receiver types; not port paths, which change
with USB enumeration.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

FORMAT = "gnss-compass-state"
VERSION = 1
FILE_NAME = "state.json"
_TMP_PREFIX = ".state-"
_TMP_SUFFIX = ".tmp"

log = logging.getLogger(__name__)


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def fingerprint(setup: dict) -> str:
    """sha256 hex of the canonical JSON of a sensor set-up description."""
    return hashlib.sha256(_canonical(setup)).hexdigest()


def sensor_fingerprint(cfg) -> str:
    """Fingerprint of the sensor configuration of a ``service.config.Config``."""
    setup = {
        "device_id": cfg.device_id,
        "imu": None if cfg.imu is None else {"setup": cfg.imu.setup, "transport": cfg.imu.transport},
        "gnss": {name: rx.type for name, rx in sorted(cfg.gnss.items())},
    }
    return fingerprint(setup)


@dataclass(frozen=True)
class Loaded:
    """Result of :meth:`StateStore.load`: the payload, or None and why it was not used."""

    payload: dict | None
    reason: str                       # "ok" or why the file was ignored
    saved_unix_s: float | None = None


class StateStore:
    """Atomic JSON state file in ``directory`` for one sensor configuration."""

    def __init__(self, directory: str | Path, fingerprint: str, *, period_s: float = 60.0,
                 wall_clock: Callable[[], float] = time.time, name: str = FILE_NAME):
        if not period_s > 0.0:
            raise ValueError("period_s must be positive")
        self.dir = Path(directory)
        self.path = self.dir / name
        self.fingerprint = fingerprint
        self.period_s = period_s
        self._wall = wall_clock
        self._t_last_save = -math.inf
        self.saves = 0
        self.save_errors = 0
        self.last_error = ""

    # ---- loading ----------------------------------------------------------------------------
    def load(self) -> Loaded:
        """Read the state file; never raises for bad content (see the module docstring)."""
        self._remove_stale_temporaries()
        res = self._read()
        if res.payload is None and res.reason != "no state file":
            log.warning("ignoring saved state %s: %s", self.path, res.reason)
        elif res.payload is not None:
            log.info("loaded saved state %s (saved at unix %.0f)", self.path, res.saved_unix_s)
        return res

    def _read(self) -> Loaded:
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return Loaded(None, "no state file")
        except OSError as e:
            return Loaded(None, f"unreadable ({e.strerror})")
        try:
            doc = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            return Loaded(None, f"bad JSON ({e})")
        if not isinstance(doc, dict):
            return Loaded(None, "bad JSON (not an object)")
        if doc.get("format") != FORMAT:
            return Loaded(None, f"not a state file (format {doc.get('format')!r})")
        if doc.get("version") != VERSION:
            return Loaded(None, f"schema version {doc.get('version')!r}, expected {VERSION}")
        body = {k: v for k, v in doc.items() if k != "sha256"}
        try:
            digest = hashlib.sha256(_canonical(body)).hexdigest()
        except ValueError as e:
            return Loaded(None, f"bad content ({e})")
        if doc.get("sha256") != digest:
            return Loaded(None, "bad checksum")
        if doc.get("fingerprint") != self.fingerprint:
            return Loaded(None, "saved for another sensor configuration (fingerprint "
                                f"{str(doc.get('fingerprint'))[:12]}..., expected {self.fingerprint[:12]}...)")
        payload, saved = doc.get("payload"), doc.get("saved_unix_s")
        if not isinstance(payload, dict) or not isinstance(saved, (int, float)):
            return Loaded(None, "bad content (payload or saved_unix_s missing)")
        return Loaded(payload, "ok", float(saved))

    def _remove_stale_temporaries(self) -> None:
        """Temporary files of a writer that died before its rename (one writer per directory)."""
        try:
            for p in self.dir.glob(f"{_TMP_PREFIX}*{_TMP_SUFFIX}"):
                p.unlink(missing_ok=True)
        except OSError as e:
            log.warning("could not clean temporary state files in %s: %s", self.dir, e.strerror)

    # ---- saving -----------------------------------------------------------------------------
    def save(self, payload: dict) -> bool:
        """Write atomically (temporary file, fsync, rename, fsync directory).

        Returns False on an OS error (disk full, read-only, ...), logged and counted: a failed
        save must not stop the daemon. A payload that is not JSON-serialisable (NaN, objects) is a
        programming error and raises ValueError / TypeError.
        """
        body = {"format": FORMAT, "version": VERSION, "fingerprint": self.fingerprint,
                "saved_unix_s": float(self._wall()), "payload": payload}
        body["sha256"] = hashlib.sha256(_canonical(body)).hexdigest()
        data = _canonical(body)
        tmp = None
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=_TMP_SUFFIX, dir=self.dir)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
            tmp = None
            dfd = os.open(self.dir, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError as e:
            self.save_errors += 1
            self.last_error = f"{e.strerror or e}"
            log.error("could not save state to %s: %s", self.path, self.last_error)
            return False
        finally:
            if tmp is not None:
                try:
                    os.unlink(tmp)
                except OSError:
                    pass
        self.saves += 1
        return True

    def due(self, now_s: float) -> bool:
        """True once every ``period_s`` (``now_s`` on any monotonic clock); the first call only
        starts the period (the state was just loaded)."""
        if self._t_last_save == -math.inf:
            self._t_last_save = now_s
            return False
        if now_s - self._t_last_save < self.period_s:
            return False
        self._t_last_save = now_s
        return True

    def maybe_save(self, now_s: float, snapshot: Callable[[], dict]) -> bool:
        """Save ``snapshot()`` if it is :meth:`due`. Returns True if it saved."""
        return self.due(now_s) and self.save(snapshot())


class StatePersistence:
    """Load at start, save periodically and at shutdown, for an estimator (module docstring).

    With ``background=True`` (the daemon) :meth:`tick` only takes the snapshot, in the caller's
    thread (the attitude loop, the only one touching the estimator), and a writer thread does
    the file work: an fsync on an SD card can take far longer than one 265 Hz step. A snapshot
    still waiting when the next one is taken is replaced (counted in ``superseded``).
    """

    def __init__(self, store: StateStore, estimator, background: bool = False):
        self.store = store
        self.estimator = estimator
        self.enabled = hasattr(estimator, "persistent_state") and hasattr(estimator, "restore_persistent_state")
        self.loaded: Loaded | None = None
        self.restore_note = ""
        self.superseded = 0
        self._pending: dict | None = None
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = False
        self._writer = None
        if background and self.enabled:
            self._writer = threading.Thread(target=self._write_loop, name="state-writer", daemon=True)
            self._writer.start()

    def _write_loop(self) -> None:
        while True:
            self._wake.wait()
            self._wake.clear()
            with self._lock:
                snap, self._pending = self._pending, None
            if snap is not None:
                self.store.save(snap)
            if self._stop:
                return

    def start(self) -> Loaded | None:
        if not self.enabled:
            log.info("estimator %s keeps no persistent state", type(self.estimator).__name__)
            return None
        self.loaded = self.store.load()
        if self.loaded.payload is not None:
            try:
                self.restore_note = self.estimator.restore_persistent_state(self.loaded.payload)
            except Exception as e:       # parses, checksum right, content not what it must be
                self.loaded = Loaded(None, f"invalid content ({type(e).__name__}: {e})")
                self.restore_note = ""
                log.warning("ignoring saved state %s: %s; it is replaced at the next save",
                            self.store.path, self.loaded.reason)
                return self.loaded
            if self.restore_note:
                log.warning("saved state partly ignored: %s", self.restore_note)
        return self.loaded

    def tick(self, now_s: float) -> bool:
        """Call from the estimator's thread; True if a save was made (or handed to the writer)."""
        if not (self.enabled and self.store.due(now_s)):
            return False
        snap = self.estimator.persistent_state()
        if self._writer is None:
            return self.store.save(snap)
        with self._lock:
            self.superseded += self._pending is not None
            self._pending = snap
        self._wake.set()
        return True

    def shutdown(self) -> bool:
        """The last save, after the estimator stopped: written here, once the writer is done."""
        if not self.enabled:
            return False
        if self._writer is not None:
            self._stop = True
            self._wake.set()
            self._writer.join()
        return self.store.save(self.estimator.persistent_state())

    def status(self) -> dict:
        return {"enabled": self.enabled, "path": str(self.store.path), "saves": self.store.saves,
                "save_errors": self.store.save_errors, "superseded": self.superseded,
                "loaded": None if self.loaded is None else self.loaded.reason,
                "restore_note": self.restore_note}
