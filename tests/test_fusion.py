"""core.fusion: the whole fusion (inertial filter + GNSS compass) on a simulated tripod through the
daemon's pipeline, against the simulator's truth; the published yaw rate and gyro bias; which GNSS
yaw the aiding takes and labels ``gnss_fixed`` (core.aiding_switch); the published yaw in [0, 360)."""

import json
import math

import numpy as np

from core.aiding_switch import GNSS_FIXED, AidingSwitch
from core.attitude import AttitudeFilter
from core.frames import FLAG_SATURATED, GYRO_DTYPE
from core.fusion import Fusion
from core.gnss.fix_records import FixEvent
from core.gnss.fusion_params import FusionParams
from core.magcal import MagCalibration
from service.config import from_dict
from service.fixer import build_fusion
from service.payloads import attitude_payload, fix_payload
from service.pipeline import Pipeline
from service.replay import replay
from sim.scenario import load_scenario
from sim.source import TRUTH
from sim.world import WorldSource

D = math.pi / 180.0
L = 0.20
T0 = 1_000_000_000
DT = 3_773_585                       # 265 Hz


# ---- the whole fusion on the simulated tripod -----------------------------------------------------

SIM_DD = {"sigma_phase_cyc": 0.012, "sigma_code_m": 0.77}      # config/sim.toml: the simulator model
SIM_FUSION = {"gnss_latency_s": 0.075}


def _simulate(trajectory: dict, duration_s: float, seed: int):
    sc = load_scenario({"scenario": {"duration_s": duration_s, "seed": seed, "start_gpst": "2024-06-24T08:20:00"},
                        "trajectory": trajectory, "gnss": {"baseline_m": L, "a": {"type": "ubx"}, "b": {"type": "ubx"}},
                        "imu": {"setup": "leveled"}})
    cfg = from_dict({"imu": {"port": "unused", "setup": "leveled"}, "gnss_dd": SIM_DD, "fusion": SIM_FUSION,
                     "gnss": {"a": {"type": "ubx", "port": "unused"}, "b": {"type": "ubx", "port": "unused"}}})
    pipe = Pipeline(cfg)
    fixes, truth, out = [], [], []
    pipe.estimator.on_fix = fixes.append

    def events():
        for ev in WorldSource(sc).events(1_000_000_000_000):
            if ev.port == TRUTH:
                truth.append(json.loads(ev.data))
            else:
                yield ev

    replay(pipe, events(), out.append)
    return pipe, fixes, truth, out


def test_fusion_on_the_simulated_tripod_turned_by_hand():
    """60 s, turned by hand up to ~40 deg/s after 10 s: fixed from the second epoch on, every fix
    the true integers, and the published heading from fixed GNSS within 3 deg of the truth."""
    pipe, fixes, truth, out = _simulate({"kind": "hand_rotation", "yaw0_deg": 30.0,
                                         "hand": {"t_start_s": 10.0, "t_end_s": 55.0}}, 60.0, 5)
    assert isinstance(pipe.estimator, Fusion)
    epochs = {round(r["tow_s"]): r for r in truth if r["type"] == "epoch"}     # 1 Hz tags
    fixed = [e for e in fixes if e.fixed]
    assert len(fixed) >= len(fixes) - 2 and fixed[0].search_s == 0.0
    for e in fixed:
        tr = epochs[round(e.t_gps_s)]
        n_true = dict(tr["dd_cycles"]) | {ref: 0 for ref in tr["refs"].values()}
        assert e.candidate == tuple(n_true[q] - n_true[e.refs[q[0]]] for q in e.svs)
        assert np.linalg.norm(np.array(e.baseline_enu_m) - np.array(tr["baseline_enu_m"])) < 0.25 * 0.19
    pay = fix_payload(fixed[-1])
    json.dumps(pay)
    for k in ("satellites", "state", "ratio", "candidates_visited", "baseline_length_m", "yaw_deg", "sigma_yaw_deg",
              "pitch_deg", "sigma_pitch_deg", "integrity", "search_s"):
        assert k in pay
    att = [r for r in truth if r["type"] == "att"]
    tt = np.array([r["t_mono_ns"] for r in att], float)
    ty = np.unwrap(np.radians([r["yaw_deg"] for r in att]))
    assert np.degrees(np.ptp(ty)) > 90.0                                  # it really turned
    first = next(i for i, o in enumerate(out) if o["source"] == "gnss_fixed")
    assert all(o["source"] != "gnss_fixed" for o in out[:first])
    assert all(o["source"] == "gnss_fixed" for o in out[first:])          # no outage in this run
    assert (out[first]["t_mono_ns"] - 1e12) * 1e-9 < 3.0                 # fixed heading within 3 s
    err = [(o["yaw_deg"] - math.degrees(np.interp(o["t_mono_ns"], tt, ty)) + 180.0) % 360.0 - 180.0
           for o in out[first:]]
    assert max(abs(e) for e in err) < 3.0
    st = pipe.estimator.status()
    assert st["counters"]["gnss_fused"] == len(fixed) and st["gnss"]["state"] == "fixed"


def test_output_yaw_rate_and_gyro_bias_follow_the_gyro():
    """The published yaw rate is the bias-corrected z rate on a level platform (Euler kinematics
    with roll = pitch = 0 reduce to psi_dot = r), in deg/s; absent axes publish no bias."""
    cfg = from_dict({"imu": {"port": "loop://", "setup": "yaw_only"}}, "t.toml")
    fus = build_fusion(cfg)
    rec = np.zeros(1, GYRO_DTYPE)[0]
    rec["rate_rps"] = (np.nan, np.nan, math.radians(12.0))
    for k in range(600):
        rec["t_ns"] = 1_000_000_000 + k * 3_773_585
        fus.on_gyro(rec)
    out = attitude_payload(0, fus.output(), 1)
    bias_z = out["gyro_bias_dps"][2]
    assert out["gyro_bias_dps"][0] is None and out["gyro_bias_dps"][1] is None
    assert abs(out["yaw_rate_dps"] - (12.0 - bias_z)) < 1e-3
    assert out["pitch_deg"] is None and out["roll_deg"] is None       # yaw_only: absent axes null


# ---- GNSS yaw aiding and the published yaw (fix events handed in) ---------------------------------

class _Link:
    """A GNSS link whose fix events the test hands in."""

    def __init__(self):
        self.events = []

    def submit(self, frame, t_rx_ns, hint):
        pass

    def poll(self):
        out, self.events = self.events, []
        return out


def _fusion():
    link = _Link()
    att = AttitudeFilter(setup="yaw_only")
    fus = Fusion(FusionParams(), att, link, switch=AidingSwitch(MagCalibration()))
    return fus, link


def _fixed(t_ns, yaw_rad, sigma_rad=0.3 * D):
    return FixEvent(t_ns, 2300, 0.0, state="fixed", yaw_rad=yaw_rad, sigma_yaw_rad=sigma_rad,
                    pitch_rad=0.0, sigma_pitch_rad=2 * D)


def _run(fus, k0, k1):
    rec = np.zeros(1, GYRO_DTYPE)[0]
    rec["rate_rps"] = (np.nan, np.nan, 0.0)
    for k in range(k0, k1):
        rec["t_ns"] = T0 + k * DT
        fus.on_gyro(rec)


def _aligned(yaw_rad):
    """A fusion whose filter has taken five fixed GNSS yaws (one a second) at ``yaw_rad``."""
    fus, link = _fusion()
    k = 0
    for i in range(5):
        _run(fus, k, k + 265)
        k += 265
        link.events.append(_fixed(T0 + (k - 10) * DT, yaw_rad))
        _run(fus, k, k + 1)
        k += 1
    assert fus.source(T0 + k * DT) == GNSS_FIXED
    assert fus.counters["gnss_fused"] == 5
    return fus, link, k


def test_gnss_yaw_refused_by_the_filter_gate_is_not_labelled_gnss_fixed():
    """A fixed GNSS yaw that passed the fixer's checks (its attitude gate floor is 10 deg) but
    that the inertial filter's NIS gate refuses leaves the filter's yaw where it was; the
    published yaw must then not be labelled ``gnss_fixed`` (docs/fusion.md: heading is
    "fused and labelled gnss_fixed only from fixed epochs with no integrity entry")."""
    fus, link, k = _aligned(40 * D)
    _run(fus, k, k + 265)
    k += 265
    link.events.append(_fixed(T0 + (k - 10) * DT, 47 * D))       # 7 deg off: NIS ~ 100 > 25
    _run(fus, k, k + 1)
    k += 1
    assert fus.counters["gnss_refused"] == 1
    yaw_pub = math.degrees(fus.output().yaw_rad)
    assert abs(yaw_pub - 40.0) < 1.0                              # the filter did not take it
    assert fus.source(T0 + k * DT) != GNSS_FIXED


def test_gnss_yaw_too_old_for_the_filter_history_is_not_labelled_gnss_fixed():
    """A fixed GNSS result older than the filter's history (FUSE_TOO_OLD, e.g. a slow search)
    is not fused; it must not keep the ``gnss_fixed`` label alive either."""
    fus, link, k = _aligned(40 * D)
    _run(fus, k, k + 2 * 265)                                     # 2 s without GNSS
    k += 2 * 265
    link.events.append(_fixed(T0 + (k - 2 * 265 + 5) * DT, 40 * D))   # measured 2 s ago (> 1.5 s)
    _run(fus, k, k + 1)
    k += 1
    assert fus.counters["gnss_refused"] == 1
    assert fus.source(T0 + k * DT) != GNSS_FIXED


def test_published_yaw_is_below_360_after_rounding():
    """yaw_deg is in [0, 360) (DESIGN.md): a yaw a hair below 360 deg must not round to 360.0,
    neither in the attitude payload nor in the fix payload."""
    fus, link = _fusion()
    fus.att.set_attitude(2 * math.pi - 1e-7, yaw_sigma_rad=1 * D)
    _run(fus, 0, 1)
    assert attitude_payload(T0, fus.output(), 1)["yaw_deg"] == 0.0
    ev = _fixed(T0, 2 * math.pi - 1e-7)
    assert fix_payload(ev)["yaw_deg"] == 0.0


def test_saturated_gyro_samples_inflate_the_yaw_sigma_at_once():
    """Gyro samples flagged FLAG_SATURATED (at or beyond the device range): the true rate is
    unknown beyond the reading, so the yaw sigma grows by the reading times the interval at each
    such sample (issue 16: the published sigma must cover an over-range turn from its start);
    unflagged samples at the same rate add only the filter's own process noise."""
    def sigma_after(flags):
        fus, link, k = _aligned(40 * D)
        rec = np.zeros(1, GYRO_DTYPE)[0]
        rec["rate_rps"] = (np.nan, np.nan, math.radians(300.0))
        rec["flags"] = flags
        s0 = fus.output().sigma_yaw_rad
        for j in range(k, k + 133):                               # 0.5 s at 300 deg/s read
            rec["t_ns"] = T0 + j * DT
            fus.on_gyro(rec)
        return s0, fus.output().sigma_yaw_rad, fus.counters["gyro_saturated"]

    s0, s_sat, n_sat = sigma_after(FLAG_SATURATED)
    _, s_ok, n_ok = sigma_after(0)
    assert n_sat == 133 and n_ok == 0
    # at least the 150 deg read in 0.5 s (the true turn may be twice the reading)
    assert math.degrees(s_sat - s0) >= 0.95 * 300.0 * 133 * DT * 1e-9
    assert math.degrees(s_ok) < 2.0
