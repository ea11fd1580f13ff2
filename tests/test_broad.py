"""analysis.broad_compare: the BROAD error metric, the frame mapping, and our filter against
imufusion and the `ahrs` package on real data (excerpts in tests/data/broad; the full trials in
the slow run when the shared data beside the repository has them)."""

import math
from pathlib import Path

import numpy as np
import pytest

from analysis import broad_compare as bc

DATA = Path(__file__).parent / "data" / "broad"


def quat_axis_angle(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[math.cos(angle / 2), math.sin(angle / 2) * axis]


def test_metric_separates_heading_and_inclination():
    rng = np.random.default_rng(0)
    q_true = rng.normal(size=(50, 4))
    q_true /= np.linalg.norm(q_true, axis=1)[:, None]
    for axis, angle, expect in (((0, 0, 1), math.radians(10), (10, 0)),      # about the vertical
                                ((1, 0, 0), math.radians(5), (0, 5)),        # tilt about east
                                ((0, 1, 0), math.radians(-3), (0, 3))):      # tilt about north
        e = quat_axis_angle(axis, angle)                                      # global-frame error
        q_est = bc._qmul(np.tile(e, (50, 1)), q_true)
        h, i = bc.broad_errors(q_est, q_true)
        np.testing.assert_allclose(np.degrees(h), expect[0], atol=1e-9)
        np.testing.assert_allclose(np.degrees(i), expect[1], atol=1e-9)
    # sign of the quaternion does not matter; NaN truth is skipped by the RMSE
    h, i = bc.broad_errors(-q_true, q_true)
    assert np.allclose(h, 0) and np.allclose(i, 0)


@pytest.fixture(scope="module")
def trials():
    return {name: bc.load_trial(DATA / f"{name}_excerpt.hdf5") for name in bc.TRIALS}


def test_frames_at_rest_match_the_truth(trials):
    # at rest (before the movement) our NED estimate mapped to ENU agrees with the optical
    # truth to the magnetometer's deviation (heading) and the accelerometer bias (tilt)
    for tr in trials.values():
        q, _ = bc.run_ours(tr)
        rest = ~tr.movement
        rest[: int(2 * tr.rate_hz)] = False            # after the first 2 s
        rest[np.argmax(tr.movement):] = False
        h, i = bc.broad_errors(q[rest], tr.quat[rest])
        assert np.nanmax(np.degrees(h)) < 2.0 and np.nanmax(np.degrees(i)) < 0.5


@pytest.fixture(scope="module")
def excerpt_rows(trials):
    return {name: {r["filter"]: r for r in bc.compare(tr)} for name, tr in trials.items()}


OURS = "ours (ESKF, full, mag)"


def test_excerpt_undisturbed_ours_at_or_below_every_peer(excerpt_rows):
    rows = excerpt_rows["02_undisturbed_slow_rotation_B"]
    print("\n" + bc.markdown(list(rows.values())))
    for peer in bc.PEERS:
        assert rows[OURS]["heading_rmse_deg"] <= rows[peer]["heading_rmse_deg"]
        assert rows[OURS]["inclination_rmse_deg"] <= rows[peer]["inclination_rmse_deg"]


def test_excerpt_disturbed(excerpt_rows):
    # heading and inclination below every peer
    rows = excerpt_rows["30_disturbed_stationary_magnet_C"]
    print("\n" + bc.markdown(list(rows.values())))
    for peer in bc.PEERS:
        assert rows[OURS]["inclination_rmse_deg"] <= rows[peer]["inclination_rmse_deg"]
        assert rows[OURS]["heading_rmse_deg"] <= rows[peer]["heading_rmse_deg"]
    c = rows[OURS]["counters"]
    assert c["mag_rejected_dip"] + c["mag_rejected_gate"] + c["mag_rejected_norm"] > 1000
    # 0.25 s accelerometer windows (120 in the motion): the fast motion's ones de-weighted (its
    # velocity carried, not gated), none of them left unused for long (no recovery needed)
    assert c["acc_deweighted"] > 40 and c["acc_recoveries"] == 0


FULL = bc.DATA_DIR


@pytest.mark.slow
@pytest.mark.skipif(not (FULL / f"{bc.TRIALS[0]}.hdf5").exists(), reason="full BROAD trials not present")
def test_full_trials_table():
    """The README table (docs/attitude.md). Achieved on the full trials: heading below every
    peer on 02 and on 30; inclination below every peer on 30, below Madgwick and Mahony on 02.
    Not achieved: imufusion's inclination on 02 (0.407 against our 0.418 deg)."""
    rows = {}
    for name in bc.TRIALS:
        rows[name] = {r["filter"]: r for r in bc.compare(bc.load_trial(FULL / f"{name}.hdf5"))}
    print("\n" + bc.markdown([r for t in rows.values() for r in t.values()]))
    r02, r30 = rows[bc.TRIALS[0]], rows[bc.TRIALS[1]]
    for peer in bc.PEERS:
        assert r02[OURS]["heading_rmse_deg"] <= r02[peer]["heading_rmse_deg"]
        assert r30[OURS]["inclination_rmse_deg"] <= r30[peer]["inclination_rmse_deg"]
        assert r30[OURS]["heading_rmse_deg"] <= r30[peer]["heading_rmse_deg"]
    for peer in ("ahrs Madgwick", "ahrs Mahony"):
        assert r02[OURS]["inclination_rmse_deg"] <= r02[peer]["inclination_rmse_deg"]
