"""core.gnss.fixer: the fixer on synthetic double differences with known integers (tests/gnss_synth:
first-epoch fix, windows, reference change, flagged and unflagged slips, integrity rejections) and
its parameters (core.gnss.fusion_params) in the configuration."""

import dataclasses
import json
import math

import numpy as np
import pytest

from analysis.acceptance_rule import dd_epoch
from analysis.ambiguity_problems import random_sky
from core.gnss.fix_records import AttitudeHint
from core.gnss.fixer import GnssFixer
from core.gnss.fusion_params import FusionParams
from core.gnss.search_windows import search_windows
from core.params import ParamError
from gnss_synth import make_dd, true_dd_amb
from service.config import ConfigError, from_dict
from service.payloads import fix_payload
from service.payloads import fix_payload

D = math.pi / 180.0
PRNS = (3, 7, 11, 16, 24, 29)
REF = 20
YAW, PITCH, L = 40.0 * D, 2.0 * D, 0.20
R_TRUE = L * np.array([math.sin(YAW) * math.cos(PITCH), math.cos(YAW) * math.cos(PITCH), math.sin(PITCH)])


def amb0():
    return {p: (p * 37) % 41 - 20 for p in (*PRNS, REF, 5)}


def hint(yaw=YAW + 8 * D, pitch=PITCH - 3 * D, sigma=6 * D, aided=False, gyro_yaw=math.nan):
    """An inertial estimate 8 deg / 3 deg off with an honest sigma (the offsets within 1.5 sigma)."""
    return AttitudeHint(0, yaw, sigma, pitch, sigma, aided, gyro_yaw)


def epochs(n, rng, amb=None, prns=PRNS, ref=REF, t0=0.0, **kw):
    amb = amb or amb0()
    return [make_dd(t0 + k, prns, ref, R_TRUE, amb, rng, **kw) for k in range(n)]


# ---- windows ------------------------------------------------------------------------------------

COV_RP = np.diag([0.01, 0.01, 0.02]) ** 2          # primary baseline noise: 1-2 cm


def test_search_windows():
    p = FusionParams()
    assert search_windows(p, "none", hint(), COV_RP).kwargs == {}
    w = search_windows(p, "length+pitch+yaw", hint(sigma=1 * D), COV_RP)
    assert w.label == "length+pitch+yaw"
    # the shell: the configured 5 cm, widened to hold the primary baseline at the shell's share
    # of max_fail_prob (1e-5): z = 4.42 of sqrt(radial variance + length_sigma^2)
    u = np.array([math.sin(YAW + 8 * D) * math.cos(PITCH - 3 * D), math.cos(YAW + 8 * D) * math.cos(PITCH - 3 * D),
                  math.sin(PITCH - 3 * D)])
    sig = math.sqrt(u @ COV_RP @ u + 0.005 ** 2)
    assert w.kwargs["length_m"] == 0.2 and w.kwargs["dlength_m"] == pytest.approx(max(0.05, 4.4172 * sig), rel=1e-3)
    assert w.p_window == pytest.approx(math.erfc(w.kwargs["dlength_m"] / sig / math.sqrt(2)), rel=1e-9)
    assert 0 < w.p_window <= 1e-5
    assert (w.prior.yaw_rad, w.prior.sigma_yaw_rad) == (YAW + 8 * D, pytest.approx(1 * D))
    assert (w.prior.length_m, w.prior.sigma_length_m) == (0.2, 0.005)
    wide = search_windows(p, "length+pitch+yaw", hint(), np.eye(3) * 0.03 ** 2)      # 3 cm: wider shell
    assert wide.kwargs["dlength_m"] == pytest.approx(4.4172 * math.sqrt(0.03 ** 2 + 0.005 ** 2), rel=1e-3)
    # the set decides which priors; an unknown angle, or a sigma beyond max_prior_sigma_deg, none
    assert search_windows(p, "length+pitch", hint(), COV_RP).label == "length+pitch"
    assert search_windows(p, "length+pitch+yaw", hint(yaw=math.nan), COV_RP).label == "length+pitch"
    assert search_windows(p, "length+pitch+yaw", hint(sigma=61 * D), COV_RP).label == "length"
    assert search_windows(p, "length+pitch+yaw", None, COV_RP).label == "length"
    # widened and dropped
    assert search_windows(p, "length+pitch+yaw", hint(), COV_RP, widen=4.0).prior.sigma_yaw_rad == pytest.approx(24 * D)
    assert search_windows(p, "length+pitch+yaw", hint(), COV_RP, use_attitude=False).label == "length"


def test_params_validated_and_in_the_configuration():
    with pytest.raises(ParamError):
        FusionParams(max_prior_sigma_deg=120.0)
    with pytest.raises(ParamError):
        FusionParams(constraints="yaw")
    with pytest.raises(ParamError):
        FusionParams(dlength_m=0.3)                                   # wider than the baseline
    with pytest.raises(ParamError):
        FusionParams(max_fail_prob=0.0)
    cfg = from_dict({"fusion": {"baseline_length_m": 0.5, "dlength_m": 0.1, "max_fail_prob": 1e-6}})
    assert cfg.section("fusion").baseline_length_m == 0.5 and cfg.section("fusion").max_fail_prob == 1e-6
    with pytest.raises(ConfigError, match="fusion.widen_after_epochs"):
        from_dict({"fusion": {"widen_after_epochs": 0}})
    with pytest.raises(ConfigError, match="fusion.ratio_min"):          # gone: no ratio test
        from_dict({"fusion": {"ratio_min": 3.0}})


# ---- the fixer on synthetic DDs -------------------------------------------------------------------

def test_first_epoch_fix_with_all_constraints():
    rng = np.random.default_rng(1)
    for dd in epochs(20, rng):
        f = GnssFixer(FusionParams())
        ev = f.update(dd, hint())
        assert ev.fixed and ev.accepted and ev.constraints == "length+pitch+yaw"
        assert ev.candidate == tuple(true_dd_amb(dd, amb0()))
        assert np.linalg.norm(np.array(ev.baseline_enu_m) - R_TRUE) < 0.02           # eqs. 25, 26
        assert abs(ev.yaw_rad - YAW) < 2 * D and ev.length_m == pytest.approx(L, abs=0.01)
        assert ev.search_s == 0.0 and ev.fixed_s == 0.0
        assert f.ff.ambiguities_cyc.size == 0                       # float ambiguities removed
        # the runner-up (analysis.time_to_detect forces it): another vector of the same rows
        assert len(ev.runner_up) == len(ev.candidate) and ev.runner_up != ev.candidate
        json.dumps(fix_payload(ev))


@pytest.mark.parametrize("k", [6, 8])
def test_priors_with_and_without_the_truth(k):
    """Random skies, one epoch: an honest inertial prior (yaw off by up to 15 deg, sigma 10 deg)
    fixes the truth; a prior 60-120 deg off with the same sigma (a wrong inertial yaw) never
    yields an accepted fix -- the phases outvote it and the conflict is refused, or nothing is
    likely enough."""
    rng = np.random.default_rng(20 + k)
    good = wrong = conflicts = 0
    for _ in range(300):
        los, el = random_sky(k, rng)
        yaw = rng.uniform(0, 2 * math.pi)
        r = L * np.array([math.sin(yaw), math.cos(yaw), 0.0])
        dd, n_true = dd_epoch(los, el, r, rng)
        h = hint(yaw=yaw + rng.uniform(-15, 15) * D, pitch=0.0, sigma=10 * D)
        ev = GnssFixer(FusionParams()).update(dd, h)
        good += ev.fixed and ev.candidate == tuple(n_true)
        assert not (ev.accepted and ev.candidate != tuple(n_true))
        off = yaw + rng.choice([-1, 1]) * rng.uniform(60, 120) * D
        ev = GnssFixer(FusionParams()).update(dd, hint(yaw=off, pitch=0.0, sigma=10 * D))
        wrong += ev.accepted
        conflicts += bool(ev.prior_conflict)
    assert good >= (280 if k == 6 else 295) and wrong == 0 and conflicts >= 200


def test_too_few_satellites_wait():
    rng = np.random.default_rng(3)
    f = GnssFixer(FusionParams())
    ev = f.update(epochs(1, rng, prns=(3, 7, 11))[0], hint())
    assert ev.state == "float" and "4 satellites (need 5)" in ev.reason and ev.nodes == 0


def test_reference_change_carries_the_integers():
    rng = np.random.default_rng(4)
    amb = amb0()
    f = GnssFixer(FusionParams())
    for dd in epochs(3, rng, amb):
        assert f.update(dd, hint()).fixed
    # reference 20 -> 16; 20 becomes an ordinary DD
    prns2 = tuple(sorted(set(PRNS) - {16} | {20}))
    for k, dd in enumerate(epochs(3, rng, amb, prns=prns2, ref=16, t0=3.0)):
        ev = f.update(dataclasses.replace(dd, prev_refs={"G": "G20"} if k == 0 else {}), hint())
        assert ev.fixed and ev.nodes == 0 and not ev.integrity             # no new search
        assert ev.candidate == tuple(true_dd_amb(dd, amb))


def test_flagged_slip_is_fixed_again_from_the_known_baseline():
    rng = np.random.default_rng(5)
    amb = amb0()
    f = GnssFixer(FusionParams())
    for dd in epochs(3, rng, amb):
        assert f.update(dd, hint()).fixed
    amb2 = {**amb, 11: amb[11] + 7}
    dd = make_dd(3.0, PRNS, REF, R_TRUE, amb2, rng, slip=(11,))
    ev = f.update(dd, hint())
    assert ev.fixed and ev.dropped == ("G11",) and ev.refixed == ("G11",) and ev.nodes == 0
    assert ev.candidate == tuple(true_dd_amb(dd, amb2))
    assert ev.n_fixed == len(PRNS)


def test_rising_satellite_is_fixed_from_the_baseline():
    rng = np.random.default_rng(6)
    amb = amb0()
    f = GnssFixer(FusionParams())
    for dd in epochs(2, rng, amb):
        assert f.update(dd, hint()).fixed
    prns2 = tuple(sorted(PRNS + (5,)))
    dd = make_dd(2.0, prns2, REF, R_TRUE, amb, rng, slip=(5,))
    ev = f.update(dd, hint())
    assert ev.fixed and ev.refixed == ("G05",) and ev.candidate == tuple(true_dd_amb(dd, amb))


def test_unflagged_slip_is_caught_by_the_residuals():
    rng = np.random.default_rng(7)
    amb = amb0()
    f = GnssFixer(FusionParams())
    for dd in epochs(3, rng, amb):
        assert f.update(dd, hint()).fixed
    amb2 = {**amb, 24: amb[24] - 1}                   # one cycle, the receivers say nothing
    dd = make_dd(3.0, PRNS, REF, R_TRUE, amb2, rng)
    ev = f.update(dd, hint())
    assert ev.fixed and "G24" in ev.dropped and ev.refixed == ("G24",)
    assert ev.candidate == tuple(true_dd_amb(dd, amb2))


def test_wrong_integers_are_rejected_and_searched_again():
    rng = np.random.default_rng(8)
    amb = amb0()
    f = GnssFixer(FusionParams())
    dd = epochs(1, rng, amb)[0]
    assert f.update(dd, hint()).fixed
    for q in list(f.ints)[:3]:                                # corrupt three integers
        f.ints[q] += 2
    ev = f.update(make_dd(1.0, PRNS, REF, R_TRUE, amb, rng), hint())
    flags = {k for k, _ in ev.integrity}
    assert flags & {"residuals", "length"}
    assert f.counts["fix_lost"] == 1
    assert ev.fixed and ev.candidate == tuple(true_dd_amb(dd, amb))     # re-searched at once


def test_length_integrity_rejects_a_fix_of_the_wrong_length():
    """Without the length window the search fixes a 0.25 m baseline; the configured 0.20 m says
    it is 25 % off, so the fix is refused (paper: 10 %)."""
    rng = np.random.default_rng(9)
    r = R_TRUE * 1.25
    f = GnssFixer(FusionParams(), constraints="none")
    evs = [f.update(make_dd(float(k), PRNS, REF, r, amb0(), rng, sc=0.05), None) for k in range(30)]
    acc = [e for e in evs if e.accepted]
    assert acc and all(not e.fixed and e.integrity[0][0] == "length" for e in acc)
    assert f.counts["rejected_length"] == len(acc)


def test_held_fix_against_the_gyro_and_an_independent_inertial_yaw():
    """core.gnss.fix_monitor: a held fix whose yaw change disagrees with the gyro's keeps its
    integers and blames the gyro (inertial_fault: the attitude side resets to it); against an
    independent (not GNSS-aided) inertial yaw beyond 5 sigma a fix accepted with that prior is
    dropped."""
    rng = np.random.default_rng(10)
    dd = epochs(4, rng)
    f = GnssFixer(FusionParams())
    assert f.update(dd[0], hint(gyro_yaw=0.0)).fixed
    ev = f.update(dd[1], hint(gyro_yaw=0.2 * D))                      # the gyro agrees
    assert ev.fixed and not ev.inertial_fault and not ev.integrity
    ev = f.update(dd[2], hint(gyro_yaw=50 * D, aided=True))           # a glitch of 50 deg
    assert ev.fixed and "the gyro by +49.8 deg" in ev.inertial_fault and not ev.integrity
    assert f.counts["inertial_fault"] == 1
    # an independent inertial yaw 40 deg off (sigma 6 deg): the fix was accepted with its prior
    ev = f.update(dd[3], hint(yaw=YAW + 40 * D, gyro_yaw=50 * D))
    assert not ev.fixed and ("yaw_gate" in {k for k, _ in ev.integrity}) and f.counts["fix_lost"] == 1
    assert ev.prior_conflict                               # searched again at once: the prior conflicts


# ---- several systems ------------------------------------------------------------------------------

MULTI = ("G03", "G07", "G16", "E04", "E11", "E27", "C06", "C09", "C21", "J02")
MULTI_REFS = {"G": "G20", "E": "E19", "C": "C23", "J": "J03"}


def amb_multi():
    return {q: (k * 37) % 41 - 20 for k, q in enumerate(MULTI + tuple(MULTI_REFS.values()) + ("E33",))}


def test_several_systems_fix_at_the_first_epoch_with_their_own_wavelengths():
    """GPS, Galileo, BeiDou (B1I, 0.192 m) and QZSS rows, each against its system's reference,
    one search over all of them: the true integers at the first epoch."""
    rng = np.random.default_rng(11)
    amb = amb_multi()
    for k in range(10):
        dd = make_dd(float(k), MULTI, MULTI_REFS, R_TRUE, amb, rng)
        ev = GnssFixer(FusionParams()).update(dd, hint())
        assert ev.fixed and ev.candidate == tuple(true_dd_amb(dd, amb))
        assert ev.n_sats == len(MULTI) + 4 and ev.satellites_by_system == {"C": 4, "E": 4, "G": 4, "J": 2}
        assert np.linalg.norm(np.array(ev.baseline_enu_m) - R_TRUE) < 0.01
        pl = fix_payload(ev)
        assert pl["satellites_by_system"] == {"beidou": 4, "galileo": 4, "gps": 4, "qzss": 2}
        assert pl["refs"] == MULTI_REFS and pl["svs"] == list(MULTI)


def test_reference_change_and_slip_within_one_system():
    """Galileo's reference moves E19 -> E04: the Galileo integers are carried (no search), the
    others untouched. Then the BeiDou reference slips: only BeiDou's integers are dropped and fixed
    again from the baseline held by the others; the fix goes on."""
    rng = np.random.default_rng(12)
    amb = amb_multi()
    f = GnssFixer(FusionParams())
    for k in range(3):
        assert f.update(make_dd(float(k), MULTI, MULTI_REFS, R_TRUE, amb, rng), hint()).fixed
    refs2 = dict(MULTI_REFS, E="E04")
    rows2 = tuple(sorted(set(MULTI) - {"E04"} | {"E19"}))
    dd = make_dd(3.0, rows2, refs2, R_TRUE, amb, rng, prev_ref={"E": "E19"})
    ev = f.update(dd, hint())
    assert ev.fixed and ev.nodes == 0 and not ev.refixed and ev.candidate == tuple(true_dd_amb(dd, amb))
    amb3 = {**amb, "C23": amb["C23"] + 5}                              # the BeiDou reference slipped
    dd = make_dd(4.0, rows2, refs2, R_TRUE, amb3, rng, ref_slip={"C"})
    ev = f.update(dd, hint())
    assert ev.fixed and set(ev.refixed) == {"C06", "C09", "C21"} and f.counts.get("fix_lost", 0) == 0
    assert ev.candidate == tuple(true_dd_amb(dd, amb3))
    # a new Galileo reference that had no integer (E33 rises as the highest): Galileo refixed
    refs4 = dict(refs2, E="E33")
    rows4 = tuple(sorted(set(rows2) | {"E04"}))
    dd = make_dd(5.0, rows4, refs4, R_TRUE, amb3, rng, slip=())
    ev = f.update(dd, hint())
    assert ev.fixed and {q for q in ev.refixed} == {"E04", "E11", "E19", "E27"}
    assert ev.candidate == tuple(true_dd_amb(dd, amb3))


def test_losing_every_group_loses_the_fix_as_with_one_system():
    """GPS alone: a reference slip still loses the fix with the old reason and a new search."""
    rng = np.random.default_rng(13)
    f = GnssFixer(FusionParams())
    for dd in epochs(2, rng):
        assert f.update(dd, hint()).fixed
    ev = f.update(make_dd(2.0, PRNS, REF, R_TRUE, amb0(), rng, ref_slip=True), hint())
    assert ("continuity", "reference satellite G20 slipped") in ev.integrity
    assert f.counts["fix_lost"] == 1


# ---- windows that cannot trap, and the re-fix's own acceptance ------------------------------------

def test_a_confidently_wrong_inertial_yaw_does_not_hold_the_search():
    """The inertial yaw 90 deg off with a 3 deg sigma (a gyro glitch the filter believes): no
    wrong fix is ever accepted, the refusals widen the priors and then drop them, and the true
    integers are fixed within ``drop_after_epochs`` epochs (issue 16: the window must never be
    what keeps the truth out)."""
    rng = np.random.default_rng(14)
    p = FusionParams()
    f = GnssFixer(p)
    fixed_at = None
    for k, dd in enumerate(epochs(p.drop_after_epochs + 5, rng)):
        ev = f.update(dd, hint(yaw=YAW + 90 * D, sigma=3 * D))
        assert not (ev.accepted and ev.candidate != tuple(true_dd_amb(dd, amb0())))
        if ev.fixed:
            fixed_at = k
            break
        assert ev.reason                                   # refused, and says why
    assert fixed_at is not None and fixed_at <= p.drop_after_epochs
    assert f.counts.get("conflict", 0) + f.counts.get("refused", 0) == fixed_at


def test_refix_of_a_risen_satellite_with_a_biased_phase_is_refused_and_the_fix_stands():
    """A satellite rises with its phase half a cycle off (multipath, a half-cycle slip): the
    re-fix from the held baseline cannot tell two integers apart, so its failure probability
    refuses it; the held integers stay and the satellite is tried again next epoch."""
    rng = np.random.default_rng(15)
    amb = amb0()
    f = GnssFixer(FusionParams())
    for dd in epochs(2, rng, amb):
        assert f.update(dd, hint()).fixed
    prns2 = tuple(sorted(PRNS + (5,)))
    dd = make_dd(2.0, prns2, REF, R_TRUE, amb, rng, slip=(5,))
    i5 = dd.svs.index("G05")
    dd.phase_cyc[i5] += 0.5
    ev = f.update(dd, hint())
    assert ev.fixed and not ev.refixed and "G05" not in f.ints and ev.n_fixed == len(PRNS)
    assert f.counts["refix_refused"] == 1
    ev = f.update(make_dd(3.0, prns2, REF, R_TRUE, amb, rng), hint())     # clean: fixed now
    assert ev.fixed and ev.refixed == ("G05",) and ev.candidate == tuple(true_dd_amb(dd, amb))
