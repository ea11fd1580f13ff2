"""`compass ttff`: the paper's experiment on the real Septentrio pair (dataset file) and on a short
simulated static scenario; the wrong-fix judge against truth integers and the truth vector;
bad dataset files."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from analysis import mask_table, ttff
from analysis.shared_data import real_data
from service.cli import main as cli

REPO = Path(__file__).resolve().parent.parent
MASK25 = REPO / "datasets" / "septentrio-1m-mask25.toml"
HAVE_REAL = (real_data("septentrio_2rx_1m_static_matrtklib") / "base.obs").is_file()
needs_real = pytest.mark.skipif(not HAVE_REAL, reason="shared/data/real/septentrio_2rx_1m_static_matrtklib "
                                                      "not beside the clone (or under $COMPASS_SHARED_DIR)")
KEYS = {"constraints", "starts", "fixes", "wrong_fixes", "wrong_fixes_length_10pct", "mean_ttff_s", "max_ttff_s"}


@needs_real
def test_real_pair_every_constraint_set(capsys, tmp_path):
    png = tmp_path / "ttff.png"
    assert cli(["ttff", str(MASK25), "--json", "--max-starts", "40", "--workers", "1", "--plot", str(png)]) == 0
    rows = {r["constraints"]: r for r in json.loads(capsys.readouterr().out)}
    assert list(rows) == ["none", "length", "length+pitch", "length+pitch+yaw"]
    for r in rows.values():
        assert KEYS <= set(r) and r["starts"] == 40
    full = rows["length+pitch+yaw"]
    assert full["fixes"] == 40 and full["wrong_fixes"] == 0 and full["mean_ttff_s"] <= 1.1
    # 6-7 satellites at 1 m: plain LAMBDA needs far longer (measured: 20 s mean over all starts)
    assert rows["none"]["mean_ttff_s"] > 3 * full["mean_ttff_s"]
    assert png.stat().st_size > 10_000


@needs_real
def test_real_pair_failure_budget_option(capsys):
    """--max-fail-prob: the row states the budget, and every accepted fix's p_fail is within it
    (the mean of values each at most 1e-12 is at most 1e-12)."""
    assert cli(["ttff", str(MASK25), "--json", "--max-starts", "5", "--workers", "1",
                "--constraints", "length+pitch+yaw", "--max-fail-prob", "1e-12"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["max_fail_prob"] == 1e-12 and row["wrong_fixes"] == 0
    assert row["fixes"] >= 1 and row["mean_p_fail"] <= 1e-12


def test_simulated_static_scenario():
    exp = ttff.load_scenario(REPO / "sim" / "scenarios" / "paper-static.toml",
                             _config(), duration_s=40.0)
    assert exp.name == "paper-static" and len(exp.epochs) >= 40 and exp.dt_s == 1.0
    assert all(e.truth.dd_cycles for e in exp.epochs)
    starts = list(range(len(exp.epochs)))
    full = ttff.summarize("length+pitch+yaw", ttff.run_set(exp, "length+pitch+yaw", starts, 1), exp)
    assert full["fixes"] == len(starts) and full["wrong_fixes"] == 0 and full["mean_ttff_s"] <= 1.05
    none = ttff.run_set(exp, "none", starts[:10], 1)
    assert all(not r.fixed or r.ttff_s > 1.0 for r in none)       # plain LAMBDA does not fix at once


def _config():
    from service.config import load
    return load(REPO / "config" / "sim.toml")


def test_judge_against_truth_integers_and_truth_vector():
    from sim.truth import TruthEpoch
    from analysis.acceptance_rule import dd_epoch
    from analysis.ambiguity_problems import random_sky
    rng = np.random.default_rng(1)
    los, el = random_sky(7, rng)
    r = np.array([0.1, 0.17, 0.01])
    dd, n_true = dd_epoch(los, el, r, rng)
    # truth integers relative to another reference (the simulator's): N(i, ref) = N(i, M) - N(ref, M)
    te = TruthEpoch(0, 0.0, 2320, 0.0, 0.0, 0.0, r, {"G": "G98"},
                    {q: int(n) + 5 for q, n in zip(dd.svs, n_true)} | {dd.refs["G"]: 5}, {}, {}, {}, {})
    truth = ttff.Epoch(0.0, dd, None, r, te)
    assert ttff.judge(truth, n_true, dd)[:2] == (False, False)
    wrong = n_true.copy()
    wrong[2] += 1
    assert ttff.judge(truth, wrong, dd)[0]
    # without truth integers: the quarter-wavelength criterion on the fixed baseline
    vec = ttff.Epoch(0.0, dd, None, r)
    assert not ttff.judge(vec, n_true, dd)[0]
    assert abs(ttff.judge(vec, n_true, dd)[3]) < 3.0                   # yaw error of the right fix, deg
    far = np.round(dd.phase_cyc - dd.h_cyc_per_m @ (r + np.array([0.0, 0.0, 0.5]))).astype(int)
    wrong_vec, wrong10, length, yaw_err = ttff.judge(vec, far, dd)
    assert wrong_vec and wrong10 and length > 0.3


def test_bad_dataset_files(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[data]\nreal = "no-such-folder"\nmaster_obs = "a"\nslave_obs = "b"\nnav = "n"\n'
                   '[truth]\nbaseline_enu_m = [0.0, 1.0, 0.0]\n')
    assert cli(["ttff", str(bad)]) == 2
    assert "data files not found" in capsys.readouterr().err
    bad.write_text('[data]\ndir = "."\nmaster_obs = "a"\nslave_obs = "b"\nnav = "n"\nbogus = 1\n')
    assert cli(["ttff", str(bad)]) == 2
    assert "data.bogus" in capsys.readouterr().err
    bad.write_text('[data]\ndir = "."\nmaster_obs = "a"\nslave_obs = "b"\nnav = "n"\n[fusion]\ndyaw_deg = 500\n'
                   '[truth]\nbaseline_enu_m = [0.0, 1.0, 0.0]\n')
    for f in "abn":
        (tmp_path / f).write_text("")
    assert cli(["ttff", str(bad)]) == 2
    assert "fusion.dyaw_deg" in capsys.readouterr().err


def test_recording_with_its_truth_file(tmp_path, capsys):
    rec = tmp_path / "rec"
    assert cli(["sim", "--scenario", str(REPO / "sim" / "scenarios" / "paper-dynamic.toml"), "--record", str(rec),
                "--duration", "20", "--truth", str(rec / "truth.jsonl")]) == 0
    capsys.readouterr()
    assert cli(["ttff", str(rec), "--json", "--workers", "1", "--constraints", "length+pitch+yaw",
                "--config", str(REPO / "config" / "sim.toml")]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["starts"] >= 20 and row["fixes"] == row["starts"] and row["wrong_fixes"] == 0


def test_simulated_scenario_with_every_system():
    """A paper scenario flown with GPS, Galileo, BeiDou and QZSS, in memory: the simulated
    u-blox byte streams carry every system (RAWX, and SFRBX through the drivers' encoders);
    every DD epoch has all four systems, the truth judges every fix, and no accepted fix is
    wrong."""
    systems = ("gps", "galileo", "beidou", "qzss")
    exp = ttff.load_scenario(REPO / "sim" / "scenarios" / "paper-static.toml",
                             ttff._config_with(str(REPO / "config" / "sim.toml"), {"systems": systems}),
                             duration_s=12.0, systems=systems)
    with_dd = [e for e in exp.epochs if e.dd is not None]
    assert len(with_dd) >= 11 and all(set(e.dd.refs) == {"G", "E", "C", "J"} for e in with_dd)
    sats = ttff.satellites_by_system(exp)
    assert set(sats) == {"gps", "galileo", "beidou", "qzss"} and sum(sats.values()) >= 30
    row = ttff.summarize("length+pitch+yaw", ttff.run_set(exp, "length+pitch+yaw", list(range(len(exp.epochs))), 1),
                         exp)
    assert row["fixes"] >= 5 and row["wrong_fixes"] == 0 and row["yaw_error_max_deg"] < 3.0


@needs_real
def test_mask_table_rows_are_those_of_compass_ttff(capsys, tmp_path):
    """analysis.mask_table (the several-systems table of README and docs/gnss-core.md): each
    of its runs equals `compass ttff` with the same mask and systems, and the Markdown line
    shows those numbers."""
    out = tmp_path / "table.json"
    args = argparse.Namespace(source=str(REPO / "datasets" / "septentrio-1m.toml"), masks="30",
                              systems=["gps", "gps,galileo,beidou,qzss"], config="config/sim.toml",
                              max_starts=6, workers=1, json=str(out))
    assert mask_table.main(args) == 0
    table = capsys.readouterr().out.splitlines()
    runs = json.loads(out.read_text())["runs"]
    assert [r["systems"] for r in runs] == ["GPS", "all four"] and len(table) == 1 + 2 + 2
    for run, line in zip(runs, table[3:]):
        assert cli(["ttff", args.source, "--json", "--max-starts", "6", "--workers", "1",
                    "--elevation-mask-deg", "30", "--systems", ",".join(run["systems_list"])]) == 0
        direct = json.loads(capsys.readouterr().out)
        assert run["rows"] == direct
        cells = line.split(" | ")
        assert cells[0] == "| 30°" and len(cells) == 7
        for r, cell in zip(direct, cells[2:6]):
            assert cell.startswith(f"{r['first_epoch_fixes']}, ")
    assert set(runs[1]["satellites_by_system"]) == {"gps", "galileo", "beidou", "qzss"}
