"""core.gnss.signals: carriers and wavelengths per (system, signal) against cssrlib's own table
(rSigRnx), the BeiDou B1I spelling of RINEX 3.02, configuration names, satellite keys."""

from __future__ import annotations

import pytest
from cssrlib.gnss import (bdt2gpst, bdt2time, gpst2bdt, gpst2time, gst2time, rSigRnx, time2bdt,
                          time2gpst)

from core.constants import LAMBDA_L1_M
from core.frames import SatObservation
from core.gnss.signals import (canonical_signal, carrier_hz, is_beidou_geo, systems_from_names,
                               wavelength_m)
from core.gnss.timescales import bdt_from_gps, gps_from_bdt, gps_from_gst

SIGNALS = [("G", "1C"), ("E", "1C"), ("E", "1X"), ("E", "1B"), ("C", "2I"), ("C", "1P"), ("C", "1D"),
           ("J", "1C"), ("G", "2W"), ("G", "5Q"), ("E", "5Q"), ("E", "7Q"), ("C", "7I"), ("C", "6I"),
           ("J", "2L"), ("J", "5Q")]


@pytest.mark.parametrize("system,signal", SIGNALS)
def test_carriers_and_wavelengths_match_cssrlib(system, signal):
    ref = rSigRnx(f"{system}C{signal}")
    assert carrier_hz(system, signal) == ref.frequency()
    assert wavelength_m(system, signal) == pytest.approx(ref.wavelength(), rel=1e-15)


def test_l1_wavelength_is_the_gps_constant_and_b1i_is_longer():
    assert wavelength_m("G", "1C") == LAMBDA_L1_M                # the same float, GPS unchanged
    assert wavelength_m("E", "1C") == wavelength_m("J", "1C") == LAMBDA_L1_M
    assert wavelength_m("C", "2I") == pytest.approx(0.192039486, abs=1e-9)


def test_glonass_fdma_needs_its_channel():
    assert carrier_hz("R", "1C", -7) == 1602e6 - 7 * 0.5625e6
    assert wavelength_m("R", "1C", 6) == pytest.approx(0.186743, abs=1e-6)
    with pytest.raises(ValueError, match="frequency channel"):
        wavelength_m("R", "1C")
    with pytest.raises(ValueError, match="no carrier"):
        carrier_hz("C", "9X")


def test_beidou_b1i_has_one_spelling():
    assert canonical_signal("C", "1I") == "2I" and canonical_signal("C", "2I") == "2I"
    assert canonical_signal("C", "1P") == "1P" and canonical_signal("E", "1C") == "1C"


def test_system_names_from_configuration():
    assert systems_from_names(["qzss", "gps"]) == ("G", "J")
    assert systems_from_names(["gps", "galileo", "beidou", "qzss"]) == ("G", "E", "C", "J")
    for bad, why in ((["gps", "gps"], "once"), (["galileo", "glonass"], "'glonass'"), ([], "non-empty"),
                     ("gps", "non-empty"), (["GPS"], "'GPS'")):
        with pytest.raises(ValueError, match=why):
            systems_from_names(bad)


def test_satellite_keys_and_beidou_geos():
    assert SatObservation(prn=5).sv == "G05" and SatObservation(prn=2, system="J").sv == "J02"
    assert SatObservation(prn=11, system="E", signal="1C").sv == "E11"
    assert [p for p in range(1, 64) if is_beidou_geo("C", p)] == [1, 2, 3, 4, 5, 59, 60, 61, 62, 63]
    assert not is_beidou_geo("G", 1)


def test_time_scales_against_cssrlib():
    """GST and BDT -> GPS time (and back) as cssrlib converts them, across week boundaries."""
    for week, sow in ((964, 604790.0), (964, 115200.0), (0, 3.5)):
        assert gps_from_bdt(week, sow) == tuple(time2gpst(bdt2gpst(bdt2time(week, sow))))
    for week, sow in ((2320, 5.0), (2320, 116400.0)):
        assert bdt_from_gps(week, sow) == tuple(time2bdt(gpst2bdt(gpst2time(week, sow))))
    assert gps_from_gst(1296, 1234.5) == tuple(time2gpst(gst2time(1296, 1234.5)))
