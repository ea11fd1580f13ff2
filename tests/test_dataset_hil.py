"""Hardware in the loop with real carrier phase: the Septentrio pair through the running daemon.

`compass sim --dataset` (the pair's RINEX observations as two u-blox receivers on pseudo-terminals,
a simulated IMU) and `compass run` on the configuration the simulator wrote, as two processes, a
zenoh subscriber here (``analysis.hil``). Judged against `compass ttff --continuous` on the same
dataset offline and the truth baseline: after the daemon's first fixed epoch every epoch fixed
offline is fixed live, the published heading while ``gnss_fixed`` is within 0.1 deg RMS of the
truth and never beyond 5 published sigmas, no fix is wrong, no alarm is raised while the
recording plays (before it and after it the ports are silent, truly); two replays of the
daemon's recording are identical and give the live run's fixes.

Default: the whole recording at the 25 deg mask (6-7 satellites) at 10x (30 s). Slow: both
datasets in real time, and the pair decimated to 30 s.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from analysis import hil
from analysis.shared_data import real_data

REPO = Path(__file__).resolve().parent.parent
needs_real = pytest.mark.skipif(not (real_data("septentrio_2rx_1m_static_matrtklib") / "base.obs").is_file(),
                                reason="shared/data/real/septentrio_2rx_1m_static_matrtklib not beside the clone")


def _check(res: dict, min_epochs: int, heading_rms_deg: float = 0.1) -> None:
    print("\n" + "\n".join(f"{k}: {v}" for k, v in res.items() if k != "work_dir"))
    assert res["exit_codes"] == {"daemon": 0, "sim": 0}
    assert res["epochs_live"] >= min_epochs and res["offline_fixed_after_first_fix"] >= min_epochs - 2
    assert res["share"] == 1.0, res["missed_epochs_tow_s"]
    assert res["wrong_fixes"] == 0
    assert res["heading_error_rms_deg"] < heading_rms_deg and res["beyond_5_sigma"] == 0
    # the receivers' streams raise nothing while the recording plays (a 30 s recording included);
    # the IMU's are the simulator's and the host's (a stall beyond 0.15 s on a loaded machine at
    # 10x), reported, judged in the real-time runs only
    gnss_alarms = [a for a in res["alarms_raised_while_playing"] if a.startswith("gnss")]
    assert gnss_alarms == [] and res["alarms_active_at_end_of_play"] == [], res["alarms_raised_while_playing"]
    if res["speed"] == 1.0:
        assert res["alarms_raised_while_playing"] == []
    assert res["replays_identical"]
    n_same, n_common = map(int, res["replay_fixes_equal_live"].split("/"))
    assert n_same == n_common == res["epochs_live"], res["replay_differs_at_tow_s"]


@needs_real
def test_mask25_through_the_daemon_at_10x(tmp_path):
    res = hil.run(str(REPO / "datasets" / "septentrio-1m-mask25.toml"), speed=10.0, work=tmp_path, log=print)
    _check(res, 300)


@pytest.mark.slow
@needs_real
@pytest.mark.parametrize("name, epochs, heading_rms_deg", [
    ("septentrio-1m", 300, 0.1), ("septentrio-1m-mask25", 300, 0.1),
    # 30 s epochs: every one a new fix from a coasting filter, gnss_fixed for 2.5 s after it
    # (measured 0.21 deg RMS, the fixes 0.09): no false alarm, the fixes still come
    ("septentrio-1m-30s", 10, 0.3)])
def test_whole_dataset_in_real_time(tmp_path, name, epochs, heading_rms_deg):
    res = hil.run(str(REPO / "datasets" / f"{name}.toml"), speed=1.0, work=tmp_path, log=print)
    _check(res, epochs, heading_rms_deg)


@pytest.mark.slow
@needs_real
def test_demo_shows_the_dataset_heading_next_to_the_truth(tmp_path, free_port, compass):
    # what `make run DATASET=septentrio-1m` runs, at 50x
    demo = compass("demo", "--dataset", REPO / "datasets" / "septentrio-1m.toml", "--speed", "50",
                   "--run-dir", tmp_path, "--zenoh-port", free_port(), "--seconds", "120")
    out, err = demo.communicate(timeout=180)
    assert demo.returncode == 0, err[-2000:]
    assert "first fixed heading" in out and "the recording has been played" in out
    rows = [line.split() for line in out.splitlines() if "gnss_fixed" in line]
    assert len(rows) > 5 and all(abs(float(r[2]) - 193.03) < 0.5 and r[4] == "193.03" for r in rows)
