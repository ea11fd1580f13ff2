"""The broadcast ephemerides that survive a restart (the daemon's state file, service.state_store).

:class:`SavedEphemerides` keeps the ephemerides seen (at most two per PRN) as
``KeplerEphemeris`` fields without ``t_rx_ns``, every system, so that a restart within their fit
interval has orbits at its first epoch instead of after 18-30 s of subframes. Restored ones wait
for the first GNSS epoch: only those whose fit interval covers its time are handed on.

Files written before the multi-system ephemeris lack ``system`` and the fields added with it
(``tgd2_s``, ``a_dot_mps``, ``delta_n_dot_rps2``): those entries load as GPS with the defaults.
"""

from __future__ import annotations

import dataclasses
import math

from core.constants import SECONDS_PER_WEEK
from core.frames import GnssEpoch, KeplerEphemeris
from core.gnss.orbit import EphemerisStore, fit_half_window_s

__all__ = ["SavedEphemerides"]

_EPH_FIELDS = tuple(f.name for f in dataclasses.fields(KeplerEphemeris) if f.name != "t_rx_ns")
_EPH_INT_FIELDS = frozenset(f.name for f in dataclasses.fields(KeplerEphemeris) if f.type in (int, "int"))
# the fields a file of the GPS-only era may lack (they take their defaults)
_EPH_OPTIONAL = frozenset({"system", "tgd2_s", "a_dot_mps", "delta_n_dot_rps2"})
_SYSTEMS = ("G", "E", "C", "J")


def _eph_dict_ok(d) -> bool:
    """A saved ephemeris: the KeplerEphemeris fields (no t_rx_ns; the multi-system ones may be
    absent), finite numbers, ints where int, a known system letter."""
    if not isinstance(d, dict) or not set(_EPH_FIELDS) - _EPH_OPTIONAL <= set(d) <= set(_EPH_FIELDS):
        return False
    for k, v in d.items():
        if k == "system":
            if v not in _SYSTEMS:
                return False
            continue
        if isinstance(v, bool) or not isinstance(v, int if k in _EPH_INT_FIELDS else (int, float)):
            return False
        if not math.isfinite(v):
            return False
    return True


class SavedEphemerides:
    """The ephemerides seen and the restored ones waiting for the first epoch."""

    def __init__(self):
        self._seen = EphemerisStore(keep_per_prn=2)
        self.restored: list[KeplerEphemeris] = []     # from the state file, not yet handed on

    def add(self, eph: KeplerEphemeris) -> None:
        self._seen.add(eph)

    def saved(self) -> list[dict]:
        """Every ephemeris seen or restored (and not yet handed on), JSON-ready."""
        store = self._seen
        ephs = [e for sv in store.svs() for e in store.all(sv)] + self.restored
        return [{k: getattr(e, k) for k in _EPH_FIELDS} for e in ephs]

    def restore(self, saved) -> int:
        """Keep the well-formed entries of a saved list until the first epoch; the number ignored."""
        saved = saved if isinstance(saved, list) else [None]
        self.restored = [KeplerEphemeris(**d) for d in saved if _eph_dict_ok(d)]
        return len(saved) - len(self.restored)

    def take_due(self, epoch: GnssEpoch) -> tuple[list[KeplerEphemeris], int]:
        """The restored ephemerides whose fit interval covers ``epoch`` (seen from now on), and
        the number of stale ones; nothing is restored after this."""
        due, stale = [], 0
        for e in self.restored:
            dt = abs((epoch.gps_week - e.week) * SECONDS_PER_WEEK + epoch.tow_s - e.toe_s)
            if dt <= fit_half_window_s(e):
                self._seen.add(e)
                due.append(e)
            else:
                stale += 1
        self.restored = []
        return due, stale
