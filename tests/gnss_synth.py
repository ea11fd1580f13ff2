"""Test helpers. ``pair``: error-free (or seeded-noise) GNSS epochs of two receivers, built from broadcast
ephemerides by solving the light-time equation directly (independent of core.gnss.dd / core.gnss.spp).

Receiver X at ECEF p_X with clock offset dt_X: its time tag is tau = T_X + dt_X, T_X the true GPS
receive time. Both receivers get the same tag, so with dt_a != dt_b they sample different true
instants (as unsteered receivers do). Model: P = c tau_flight + c dt_X - c dt_sv;
phi = P / lambda + N; D = -d phi / dt (numerical). No atmosphere (identical at both antennas).
``make_dd``: a DdEpoch straight from line-of-sight vectors, a baseline and per-satellite integer
SD ambiguities, with SD noise drawn per satellite so the DD noise has exactly dd_covariance."""

import math

import numpy as np

from core.constants import C_MPS
from core.gnss.dd import DdEpoch, dd_covariance
from core.frames import GnssEpoch, SatObservation
from core.geodesy import ecef_to_geodetic, enu_rotation, geodetic_to_ecef
from core.gnss.orbit import sagnac_rotate, sat_state
from core.gnss.signals import PREFERRED_SIGNALS, wavelength_m

SITE_LLH = (math.radians(35.1347), math.radians(136.9776), 105.0)


def obs_at(eph, week, t_true, pos, dt_rx):
    """(pseudorange m, receiver-to-satellite vector ECEF m) of EPH received at POS at true GPS
    time T_TRUE by a receiver with clock offset DT_RX s: the light-time equation solved by
    iteration, Earth rotation during the flight applied."""
    tau = 0.07
    for _ in range(10):
        st = sat_state(eph, week, t_true - tau)
        tau = np.linalg.norm(sagnac_rotate(st.pos_m, tau) - pos) / C_MPS
    st = sat_state(eph, week, t_true - tau)
    pr = C_MPS * (tau + dt_rx - st.clock_s)
    return pr, sagnac_rotate(st.pos_m, tau) - pos


def visible(ephs, week, t, pos, mask_deg=10.0):
    lat, lon, _ = ecef_to_geodetic(pos)
    rot = enu_rotation(lat, lon)
    out = []
    for e in ephs:
        _, d = obs_at(e, week, t, pos, 0.0)
        u = rot @ (d / np.linalg.norm(d))
        if math.degrees(math.asin(u[2])) >= mask_deg:
            out.append(e)
    return out


def _key(e, d):
    """A dict keyed by GPS PRN (int) or by satellite ("E11"): the entry of ephemeris e."""
    return e.sv if e.sv in d else (e.prn if e.system == "G" and e.prn in d else None)


def epoch_of(rx_id, ephs, week, tag, pos, dt_rx, amb, noise=None, cn0=45.0, flags=None):
    """One receiver epoch (every system of ``ephs``, on its first preferred signal). ``amb``:
    prn (GPS) or sv -> integer ambiguity (cycles). ``noise``: (rng, sigma_pr_m, sigma_cp_cyc) or
    None. ``flags``: prn or sv -> dict of SatObservation overrides."""
    t_true = tag - dt_rx
    sats = []
    for e in ephs:
        signal = PREFERRED_SIGNALS[e.system][0]
        lam = wavelength_m(e.system, signal)
        pr, _ = obs_at(e, week, t_true, pos, dt_rx)
        h = 0.01
        pr1, _ = obs_at(e, week, t_true + h, pos, dt_rx)
        pr0, _ = obs_at(e, week, t_true - h, pos, dt_rx)
        dop = -(pr1 - pr0) / (2 * h) / lam
        k = _key(e, amb)
        cp = pr / lam + (amb[k] if k is not None else 0)
        if noise is not None:
            rng, s_pr, s_cp = noise
            pr += rng.normal(0.0, s_pr)
            cp += rng.normal(0.0, s_cp)
        kw = dict(prn=e.prn, system=e.system, signal=signal, pseudorange_m=pr, carrier_phase_cyc=cp,
                  doppler_hz=dop, cn0_dbhz=cn0)
        if flags and _key(e, flags) is not None:
            kw.update(flags[_key(e, flags)])
        sats.append(SatObservation(**kw))
    return GnssEpoch(rx_id, week, tag, int(tag * 1e9), tuple(sats))


def pair(ephs, week, tag, r_enu, dt_a=-2.4e-4, dt_b=2.7e-4, amb_a=None, amb_b=None, noise=None,
         flags_a=None, flags_b=None, cn0_b=45.0):
    pos_a = geodetic_to_ecef(*SITE_LLH)
    pos_b = pos_a + enu_rotation(SITE_LLH[0], SITE_LLH[1]).T @ np.asarray(r_enu, dtype=float)
    ea = epoch_of("a", ephs, week, tag, pos_a, dt_a, amb_a or {}, noise, flags=flags_a)
    eb = epoch_of("b", ephs, week, tag, pos_b, dt_b, amb_b or {}, noise, cn0=cn0_b, flags=flags_b)
    return ea, eb


def sv_of(p) -> str:
    """A GPS PRN (int) or a satellite name as the satellite name."""
    return p if isinstance(p, str) else f"G{p:02d}"


def _number(p) -> int:
    return p if not isinstance(p, str) else int(p[1:]) + 40 * "GECJ".index(p[0])


def los_at(prn, t):
    """A slowly moving unit line of sight per satellite (upper hemisphere)."""
    prn = _number(prn)
    az = 0.7 * prn + 2e-4 * t * (1 + prn % 3)
    el = 0.25 + 0.09 * (prn % 11) + 1e-4 * t
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def make_dd(t, prns, ref, r, amb_sd, rng, sp=0.004, sc=0.3, slip=(), ref_slip=False, prev_ref=None):
    """DD epoch with SD noise drawn per satellite, so the DD noise has exactly dd_covariance.

    ``prns``/``ref``: GPS PRNs (ints) or satellites ("E11"); ``ref`` a single reference, or a
    dict group -> reference (one per system: then each satellite is differenced against its
    system's reference). ``amb_sd``, ``slip``: keyed like ``prns``. ``ref_slip``: True (every
    group) or a set of groups; ``prev_ref``: a reference or dict group -> previous reference."""
    refs = {g: sv_of(m) for g, m in ref.items()} if isinstance(ref, dict) else {sv_of(ref)[0]: sv_of(ref)}
    key = {sv_of(p): p for p in list(prns) + list(ref.values() if isinstance(ref, dict) else [ref])}
    svs = tuple(sv_of(p) for p in prns)
    row_ref = tuple(refs[q[0]] for q in svs)
    allp = list(svs) + list(refs.values())
    los = {p: los_at(p, t) for p in allp}
    el = {p: math.asin(los[p][2]) for p in allp}
    lam = {p: wavelength_m(p[0], PREFERRED_SIGNALS[p[0]][0]) for p in allp}
    var_p = {p: 2 * (sp / math.sin(el[p])) ** 2 for p in allp}
    var_c = {p: 2 * (sc / math.sin(el[p])) ** 2 for p in allp}
    sd_phase, sd_code = {}, {}
    for p in sorted(allp, key=_number):                 # draws keyed by PRN, not by role
        sd_phase[p] = los[p] @ r / lam[p] + amb_sd[key[p]] + rng.normal(0, math.sqrt(var_p[p]))
        sd_code[p] = los[p] @ r + rng.normal(0, math.sqrt(var_c[p]))
    n = len(svs)
    if ref_slip is True:
        ref_slip = set(refs)
    prev = ({} if prev_ref is None else {g: sv_of(m) for g, m in prev_ref.items()} if isinstance(prev_ref, dict)
            else {sv_of(prev_ref)[0]: sv_of(prev_ref)})
    return DdEpoch(
        week=2320, tow_s=t, t_gps_s=t, refs=refs, prev_refs=prev, ref_slips=frozenset(ref_slip or ()),
        svs=svs, row_ref=row_ref, wavelength_m=np.array([lam[q] for q in svs]),
        phase_cyc=np.array([sd_phase[q] - sd_phase[m] for q, m in zip(svs, row_ref)]),
        code_m=np.array([sd_code[q] - sd_code[m] for q, m in zip(svs, row_ref)]),
        h_cyc_per_m=np.array([(los[q] - los[m]) / lam[q] for q, m in zip(svs, row_ref)]).reshape(n, 3),
        cov_phase_cyc2=dd_covariance(np.array([var_p[q] for q in svs]), np.array([var_p[m] for m in row_ref]),
                                     row_ref),
        cov_code_m2=dd_covariance(np.array([var_c[q] for q in svs]), np.array([var_c[m] for m in row_ref]),
                                  row_ref),
        slip=np.array([key[q] in slip for q in svs], dtype=bool),
        el_rad=np.array([el[q] for q in svs]), az_rad=np.zeros(n),
        los_enu=np.array([los[q] for q in svs]).reshape(n, 3), ref_el_rad={m: el[m] for m in refs.values()},
        ref_los_enu={m: los[m] for m in refs.values()}, master_ecef_m=np.zeros(3),
        lat_rad=0.6, lon_rad=2.4, clock_a_s=0.0, clock_b_s=0.0, align_s=0.0)


def true_dd_amb(dd, amb_sd):
    """The DD integers of ``dd`` from SD integers keyed by GPS PRN or by satellite."""
    def n(sv):
        return amb_sd[sv] if sv in amb_sd else amb_sd[int(sv[1:])]
    return np.array([n(q) - n(m) for q, m in zip(dd.svs, dd.row_ref)])
