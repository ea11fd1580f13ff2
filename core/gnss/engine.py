"""The fixer side of the compass: broadcast ephemerides, pairing of the master (a) and slave (b)
epochs, double differences (``core.gnss.dd``) and one ``core.gnss.fixer.GnssFixer``. Input:
``on_frame(frame, t_rx_ns, hint)``; output: one ``FixEvent`` per paired epoch. Pure
computation: the daemon runs it in the fixer thread (``service/fixer.py``), replay and tests in
the caller's thread (``core.fusion.SyncLink``)."""

from __future__ import annotations

from collections import deque

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris, KlobucharIono
from core.geodesy import ecef_to_geodetic
from core.gnss.dd import DdBuilder, DdParams
from core.gnss.fix_records import AttitudeHint, FixEvent, IntegrityEvent
from core.gnss.fixer import GnssFixer
from core.gnss.float_filter import FloatFilterParams
from core.gnss.fusion_params import FusionParams
from core.gnss.orbit import EphemerisStore
from core.gnss.signals import SYSTEM_NAMES

__all__ = ["GnssFrontEnd", "GnssEngine"]


def _named(by_letter: dict) -> dict:
    """{"G": 9, "E": 7} -> {"gps": 9, "galileo": 7} (the names of the configuration)."""
    return {SYSTEM_NAMES.get(k, k): v for k, v in sorted(by_letter.items())}


class GnssFrontEnd:
    """Ephemerides and both receivers' epochs in; (epoch_a, dd or None, hint) per matched pair out.

    Epochs of a (master) and b (slave) are matched by time tag within ``max_tag_offset_s``.
    Whichever arrives first waits until the other receiver's stream has gone past its time tag
    (each receiver's epochs come in time order, so it can no longer be matched: counted
    ``unpaired``), and at most ``max_pending`` epochs of a receiver wait (the oldest goes when
    the other receiver is silent). Not a bound in GPS time: one receiver's epochs may reach the
    daemon several seconds of GPS time ahead of the other's when a stalled stream delivers a
    burst (a recording played faster than real time on a loaded host), and they must still be
    paired. A DdEpoch of None comes with the builder's reason in ``builder.last_reason``."""

    def __init__(self, dd_params: DdParams = DdParams(), max_pending: int = 32):
        self.store = EphemerisStore()
        self.builder = DdBuilder(self.store, dd_params)
        self.max_pending = max_pending
        self._pending: dict[str, list] = {"a": [], "b": []}
        self._latest: dict[str, float] = {}       # each receiver's newest epoch time (GPS s)
        self.counters = {"epochs_a": 0, "epochs_b": 0, "paired": 0, "unpaired": 0, "ephemerides": 0,
                         "foreign": 0, "other_frames": 0}
        self.observations_by_system: dict[str, dict[str, int]] = {"a": {}, "b": {}}   # latest epoch
    @staticmethod
    def _t(e: GnssEpoch) -> float:
        return e.gps_week * SECONDS_PER_WEEK + e.tow_s

    def on_frame(self, frame, hint: AttitudeHint | None = None) -> list:
        c = self.counters
        if isinstance(frame, KeplerEphemeris):
            c["ephemerides"] += self.store.add(frame)
            return []
        if isinstance(frame, KlobucharIono):
            self.store.iono = frame
            return []
        if not isinstance(frame, GnssEpoch):
            c["other_frames"] += 1
            return []
        rid = frame.receiver_id
        if rid not in ("a", "b"):
            c["foreign"] += 1
            return []
        c[f"epochs_{rid}"] += 1
        self.observations_by_system[rid] = frame.count_by_system()
        other = "b" if rid == "a" else "a"
        t = self._t(frame)
        self._latest[rid] = t
        tol = self.builder.params.max_tag_offset_s
        waiting = self._pending[other]
        keep = [(e2, h2) for e2, h2 in waiting if self._t(e2) >= t - tol]   # the rest: passed by this one
        c["unpaired"] += len(waiting) - len(keep)
        self._pending[other] = keep
        for j, (e2, h2) in enumerate(keep):
            if abs(self._t(e2) - t) <= tol:
                del keep[j]
                ea, eb, h = (frame, e2, hint) if rid == "a" else (e2, frame, h2)
                c["paired"] += 1
                return [(ea, self.builder.build(ea, eb), h)]
        if self._latest.get(other, -1e300) > t + tol:     # the other receiver has passed it
            c["unpaired"] += 1
            return []
        mine = self._pending[rid]
        mine.append((frame, hint))
        if len(mine) > self.max_pending:
            del mine[0]
            c["unpaired"] += 1
        return []


class GnssEngine:
    """The fixer side: front end + one :class:`GnssFixer`; ``on_frame`` -> list of FixEvent."""

    def __init__(self, params: FusionParams = FusionParams(), dd_params: DdParams = DdParams(),
                 float_params: FloatFilterParams = FloatFilterParams()):
        self.params = params
        self.front = GnssFrontEnd(dd_params)
        self.fixer = GnssFixer(params, float_params)
        self.last_event: FixEvent | None = None
        self.integrity_events: deque[IntegrityEvent] = deque(maxlen=8)     # the newest
        self.counters = {"epochs": 0, "fixed_epochs": 0, "float_epochs": 0, "no_solution": 0}

    def on_frame(self, frame, t_rx_ns: int = 0, hint: AttitudeHint | None = None) -> list[FixEvent]:
        out = []
        for ea, dd, h in self.front.on_frame(frame, hint):
            self.counters["epochs"] += 1
            if dd is None:
                ev = FixEvent(h.t_ns if h is not None else -1, ea.gps_week, ea.tow_s,
                              reason=f"no double differences: {self.front.builder.last_reason}")
                self.counters["no_solution"] += 1
            else:
                ev = self.fixer.update(dd, h)
                ev.position = (dd.lat_rad, dd.lon_rad, float(ecef_to_geodetic(dd.master_ecef_m)[2]))
                self.counters["fixed_epochs" if ev.fixed else "float_epochs"] += 1
                for flag, why in ev.integrity:
                    self.integrity_events.append(IntegrityEvent(ev.week, ev.t_gps_s, flag, why))
            self.last_event = ev
            out.append(ev)
        return out

    def status(self) -> dict:
        """Counters and the last epoch's state (the integrity events are :attr:`integrity_events`)."""
        ev = self.last_event
        return {"state": ev.state if ev is not None else "none",
                "satellites": ev.n_sats if ev is not None else 0,
                "epochs": dict(self.counters), "front_end": dict(self.front.counters),
                "observations_by_system": {rid: _named(c) for rid, c in self.front.observations_by_system.items()},
                "ephemerides_by_system": _named(self.front.store.count_by_system()),
                "dd_rejected": dict(self.front.builder.rejected),
                "slips": {"a": dict(self.front.builder.slip_a.counts), "b": dict(self.front.builder.slip_b.counts)},
                "fixer": dict(self.fixer.counts)}
