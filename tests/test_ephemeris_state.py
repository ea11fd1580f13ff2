"""The broadcast ephemerides in the daemon's saved state (core.fusion.Fusion.persistent_state,
core.gnss.ephemeris_state): save -> JSON -> restore; at the first epoch the restored ephemerides
inside their fit interval reach the engine's store, which then selects the same ephemerides as
the original one."""

from __future__ import annotations

import dataclasses
import json

from core.attitude import AttitudeFilter
from core.frames import GnssEpoch
from core.fusion import Fusion, SyncLink
from core.gnss.engine import GnssEngine
from core.gnss.fusion_params import FusionParams
from analysis.shared_data import real_data
from drivers.gnss.rinex import read_nav
from tests.test_aid_eph import _sim_ephemeris


def _fusion():
    return Fusion(FusionParams(), AttitudeFilter(setup="leveled"), SyncLink(GnssEngine()))


def test_fusion_saves_and_restores_the_ephemerides():
    ephs = [e for e in _sim_ephemeris() if e.toe_s == _sim_ephemeris()[0].toe_s]
    assert len({e.prn for e in ephs}) == len(ephs) >= 3
    stale = dataclasses.replace(ephs[0], prn=31, toe_s=ephs[0].toe_s - 4 * 3600.0)
    f1 = _fusion()
    for e in ephs + [stale]:
        f1.on_gnss(dataclasses.replace(e, t_rx_ns=5), 5)
    state = json.loads(json.dumps(f1.persistent_state()))
    assert len(state["ephemerides"]) == len(ephs) + 1 and "t_rx_ns" not in state["ephemerides"][0]
    f2 = _fusion()
    assert f2.restore_persistent_state(state) == ""
    store2 = f2.link.engine.front.store
    assert len(store2) == 0                                     # nothing before the first epoch
    week, tow = ephs[0].week, ephs[0].toe_s + 1800.0
    f2.on_gnss(GnssEpoch("a", week, tow, 0, ()), 0)
    assert f2.counters["ephemerides_restored"] == len(ephs)
    assert f2.counters["ephemerides_restored_stale"] == 1       # outside its fit interval
    store1 = f1.link.engine.front.store
    for e in ephs:
        assert store2.select(e.sv, week, tow) == dataclasses.replace(store1.select(e.sv, week, tow), t_rx_ns=0)
    assert store2.select("G31", week, tow) is None
    # the restored ones are saved again, and bad entries are reported, never raised
    assert len(f2.persistent_state()["ephemerides"]) == len(ephs)
    good = state["ephemerides"][1]
    state["ephemerides"][0] = {"prn": 1}
    state["ephemerides"].append(dict(good, week="2320"))
    state["ephemerides"].append(dict(good, toe_s=None))
    f3 = _fusion()
    assert "3 saved ephemerides ignored" in f3.restore_persistent_state(state)
    f3.on_gnss(GnssEpoch("a", week, tow, 0, ()), 0)
    assert f3.counters["ephemerides_restored"] == len(ephs) - 1
    f4 = _fusion()
    assert "1 saved ephemerides ignored" in f4.restore_persistent_state(dict(state, ephemerides=7))
    assert f4.restore_persistent_state({k: v for k, v in state.items() if k != "ephemerides"}) == ""


def test_a_state_file_of_the_gps_only_era_still_loads():
    """Saved entries without ``system`` (and the fields added with it) load as GPS; an unknown
    system letter is ignored like any malformed entry."""
    e = _sim_ephemeris()[0]
    new = {k: v for k, v in dataclasses.asdict(e).items() if k != "t_rx_ns"}
    old = {k: v for k, v in new.items() if k not in ("system", "tgd2_s", "a_dot_mps", "delta_n_dot_rps2")}
    f = _fusion()
    why = f.restore_persistent_state({"ephemerides": [old, dict(new, system="E"), dict(new, system="R")]})
    assert why.endswith("; 1 saved ephemerides ignored (bad fields)")
    assert [(r.system, r.prn) for r in f._ephemerides.restored] == [("G", e.prn), ("E", e.prn)]
    assert f._ephemerides.restored[0] == dataclasses.replace(e, t_rx_ns=0)


def test_every_system_is_saved_and_restored():
    """The real mixed navigation file through save -> JSON -> restore: at the first epoch the
    restored store selects the same ephemerides of GPS, Galileo, BeiDou and QZSS as the original
    (at most two per satellite are kept), and the status counts them per system."""
    nav = read_nav(real_data("septentrio_2rx_1m_static_matrtklib", "base.nav"))
    f1 = _fusion()
    for e in nav.ephemerides:
        f1.on_gnss(e, 0)
    state = json.loads(json.dumps(f1.persistent_state()))
    assert {d.get("system") for d in state["ephemerides"]} == {"G", "E", "C", "J"}
    f2 = _fusion()
    assert f2.restore_persistent_state(state) == ""
    week, tow = 2320, 116500.0
    f2.on_gnss(GnssEpoch("a", week, tow, 0, ()), 0)
    s1, s2 = f1.link.engine.front.store, f2.link.engine.front.store
    used = [sv for sv in s1.svs() if s1.select(sv, week, tow) is not None]
    assert {sv[0] for sv in used} == {"G", "E", "C", "J"} and len(used) >= 50
    for sv in used:
        assert s2.select(sv, week, tow) == s1.select(sv, week, tow)
    counts = f2.link.engine.status()["ephemerides_by_system"]
    assert set(counts) == {"gps", "galileo", "beidou", "qzss"} and counts["beidou"] >= 25
