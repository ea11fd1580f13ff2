"""NMEA 0183 heading output (service.nmea): sentences against published real-device sentences,
formatting edge cases, an independent parser (pynmeagps) on fuzzed payloads, the rate gate,
the writer on loop:// and on a real pty (read back, parsed, checksums verified), a full and a
vanished port (counted, the caller never blocks), and the [nmea] configuration."""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tomllib
import tty
from pathlib import Path

import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st
from pynmeagps import VALCKSUM, NMEAReader

from drivers.gnss import nmea_scan
from service import nmea
from service.config import ConfigError, NmeaConfig, build, from_dict

REPO = Path(__file__).resolve().parent.parent

# Sentences as published, with their checksums, from independent sources (real device output
# where there is one). Each also passes drivers.gnss.nmea_scan.match, written independently.
PUBLISHED = [
    # Hemisphere VS100 (a Vector GNSS compass) on R/V Sally Ride, NOAA PSL raw log
    # https://downloads.psl.noaa.gov/psd3/cruises/PISTON_2019/Sally_Ride/flux/Raw/19259/gps01925920_raw.txt
    "$GPHDT,228.02,T*0F", "$GPHDT,227.45,T*03", "$GPHDT,227.17,T*04",
    # the same VS100 on R/V Ronald H. Brown, NOAA PSL raw log
    # https://downloads.psl.noaa.gov/psd3/cruises/ATOMIC_2020/RHB/flux/Raw_Share/20041/gps02004107_raw.txt
    "$GPHDT,67.87,T*3B", "$GPHDT,68.65,T*38",
    # ship's GNSS log of the Antarctic Circumnavigation Expedition 2016/17 (github cpina/ace-it-presentation)
    "$GPHDT,232.39,T*0C", "$GPROT,-000.16,A*2B",
    # Navis NavDP-4000 manual, THS example
    # https://manualshive.com/en/manual/navis/navdp-4000-series/3589056?page=279
    "$HETHS,316.70,E*1A", "$HEHDM,311.40,M*18",
    # Hemisphere $PSAT,HPR from R/V Ronald H. Brown (roll empty: a two-antenna Vector), NOAA PSL
    # https://downloads.psl.noaa.gov/psd3/cruises/CLIVAR_2010/RHB/flux/Processed/2010070/heading%20COG,VOG%20formats.txt
    "$PSAT,HPR,235410.50,89.58,3.35,,N*01", "$PSAT,HPR,235410.90,89.57,3.25,,N*03",
    # Honeywell HMR3000 manual, $PTNTHPR examples (a different proprietary layout; checksum only)
    # https://manualshive.com/ru/manual/honeywell/hmr3000-truepoint/21376?page=17
    "$PTNTHPR,59.6,N,-0.2,N,-3.0,N*0F", "$PTNTHPR,,N,-1.5,N,,P*03",
]


@pytest.mark.parametrize("published", PUBLISHED)
def test_sentence_checksum_matches_published(published):
    body = published[1:published.index("*")]
    assert nmea.sentence(body) == published.encode() + b"\r\n"
    line = published.encode() + b"\r\n"
    assert nmea_scan.match(line, 0, len(line)) == (nmea_scan.OK, len(line))


def test_formatters_reproduce_published_device_output():
    assert nmea.hdt("GP", 228.02) == b"$GPHDT,228.02,T*0F\r\n"
    assert nmea.hdt("GP", 67.87) == b"$GPHDT,67.87,T*3B\r\n"
    assert nmea.ths("HE", 316.70, "E") == b"$HETHS,316.70,E*1A\r\n"
    tod = 23 * 3600 + 54 * 60 + 10.50
    assert nmea.psat_hpr(89.58, 3.35, math.nan, "N", 2, tod) == b"$PSAT,HPR,235410.50,89.58,3.35,,N*01\r\n"


def parse(line: bytes):
    """pynmeagps, an independent parser, with checksum validation."""
    return NMEAReader.parse(line, validate=VALCKSUM)


def test_independent_parser_rejects_a_bad_checksum():
    with pytest.raises(Exception):
        parse(b"$GPHDT,228.02,T*0E\r\n")


@pytest.mark.parametrize("yaw, decimals, text", [
    (359.995, 2, "0.00"), (359.9949, 2, "359.99"), (359.6, 0, "0"), (0.0, 2, "0.00"),
    (-0.0, 2, "0.00"), (-1e-12, 2, "0.00"), (-90.0, 1, "270.0"), (720.5, 1, "0.5"),
    (123.456, 1, "123.5"), (123.4, 3, "123.400"), (359.99999, 4, "0.0000"),
])
def test_heading_format(yaw, decimals, text):
    assert nmea.fmt_heading(yaw, decimals) == text
    assert parse(nmea.hdt("GP", yaw, decimals)).headingT == float(text)


@pytest.mark.parametrize("x, decimals, text", [
    (-35.6, 1, "-35.6"), (35.6, 1, "35.6"), (-0.004, 2, "0.00"), (-0.0, 1, "0.0"),
    (-12.345, 1, "-12.3"), (math.nan, 2, ""), (math.inf, 2, ""), (-math.inf, 2, ""), (None, 2, ""),
])
def test_signed_format(x, decimals, text):
    assert nmea.fmt_signed(x, decimals) == text


@pytest.mark.parametrize("tod, text", [(0.0, "000000.00"), (86399.994, "235959.99"), (86399.996, "235959.99"),
                                       (3723.456, "010203.46"), (None, ""), (math.nan, ""), (-1.0, ""),
                                       (86400.0, "")])
def test_utc_format(tod, text):
    assert nmea.fmt_utc(tod) == text


def test_rot_sign_units_and_invalid():
    m = parse(nmea.rot("GP", -35.6, 1))
    assert (m.rot, m.valid) == (-35.6, "A")                  # negative: bow turns to port
    assert nmea.rot("GP", math.nan) == nmea.sentence("GPROT,,V")
    p = {"t_mono_ns": 0, "yaw_deg": 10.0, "source": "inertial_gyro", "yaw_rate_dps": -0.5}
    assert nmea.encode(p, "HE", ["ROT"], 1) == [nmea.sentence("HEROT,-30.0,A")]   # deg/s -> deg/min
    assert nmea.encode({**p, "yaw_rate_dps": math.nan}, "HE", ["ROT"]) == [nmea.sentence("HEROT,,V")]
    del p["yaw_rate_dps"]
    assert nmea.encode(p, "HE", ["ROT", "HDT"]) == [nmea.hdt("HE", 10.0)]         # no rate: no ROT
    p["yaw_rate_dps"] = None                                                      # null on zenoh: none
    assert nmea.encode(p, "HE", ["ROT", "HDT"]) == [nmea.hdt("HE", 10.0)]


@pytest.mark.parametrize("source, simulated, mode", [
    ("gnss_fixed", False, "A"), ("inertial_mag", False, "E"), ("inertial_gyro", False, "E"),
    ("gnss_float", False, "V"), ("unknown", False, "V"), (None, False, "V"),
    ("gnss_fixed", True, "S"), ("inertial_gyro", True, "S"), ("gnss_float", True, "V"), (["gnss_fixed"], False, "V"),
])
def test_ths_mode_from_source(source, simulated, mode):
    p = {"t_mono_ns": 0, "yaw_deg": 42.0, "source": source}
    out = nmea.encode(p, "GP", ["HDT", "THS"], 2, simulated)
    ths = parse(out[-1])
    assert ths.mi == mode
    if mode == "V":
        assert out == [nmea.sentence("GPTHS,,V")]            # no HDT, empty THS heading
    else:
        assert [parse(s).headingT for s in out[:-1]] == [42.0] and ths.headt == 42.0


@pytest.mark.parametrize("yaw", [math.nan, math.inf, None, "north"])
def test_no_valid_heading_no_hdt_no_hpr_and_never_nan(yaw):
    p = {"t_mono_ns": 0, "yaw_deg": yaw, "source": "gnss_fixed", "pitch_deg": 1.0}
    if yaw is None:
        del p["yaw_deg"]
    out = nmea.encode(p, "GP", nmea.SENTENCES)
    assert out == [nmea.sentence("GPTHS,,V")]


def test_psat_hpr_type_and_missing_angles():
    p = {"t_mono_ns": 0, "yaw_deg": 89.58, "source": "gnss_fixed", "pitch_deg": 3.35}
    assert nmea.encode(p, "GP", ["PSAT,HPR"]) == [nmea.sentence("PSAT,HPR,,89.58,3.35,,N")]
    p.update(source="inertial_mag", pitch_deg=math.nan, roll_deg=-1.234, utc="2024-06-24T12:00:00.000Z")
    assert nmea.encode(p, "GP", ["PSAT,HPR"]) == [nmea.sentence("PSAT,HPR,120000.00,89.58,,-1.23,G")]
    p.update(pitch_deg=None, roll_deg=None, utc="2024-06-24T23:54:10.504Z")       # nulls as on zenoh
    assert nmea.encode(p, "GP", ["PSAT,HPR"]) == [nmea.sentence("PSAT,HPR,235410.50,89.58,,,G")]
    p.update(utc=None)
    assert nmea.encode(p, "GP", ["PSAT,HPR"]) == [nmea.sentence("PSAT,HPR,,89.58,,,G")]


@pytest.mark.parametrize("body", ["GPHDT,1*2,T", "GP$HDT", "GPTXT,a\r\n", "P" + "X" * 76])
def test_sentence_rejects_bad_framing(body):
    with pytest.raises(ValueError):
        nmea.sentence(body)
    assert len(nmea.sentence("P" + "X" * 75)) == nmea.MAX_SENTENCE_LEN


anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.none(),
                     st.integers(-10**6, 10**6), st.text(max_size=3))


@settings(max_examples=300, deadline=None)
@given(yaw=anything, rate=anything, pitch=anything, roll=anything,
       utc=st.one_of(anything, st.datetimes().map(lambda d: d.isoformat() + "Z")),
       source=st.sampled_from(["gnss_fixed", "gnss_float", "inertial_mag", "inertial_gyro", "x"]),
       decimals=st.integers(0, 4), simulated=st.booleans())
def test_fuzz_every_sentence_valid_or_rejected(yaw, rate, pitch, roll, utc, source, decimals, simulated):
    p = {"t_mono_ns": 0, "yaw_deg": yaw, "source": source, "yaw_rate_dps": rate,
         "pitch_deg": pitch, "roll_deg": roll, "utc": utc}
    try:
        out = nmea.encode(p, "HE", nmea.SENTENCES, decimals, simulated)
    except ValueError:          # a field too long for 82 characters (absurd pitch, roll or rate)
        return
    for line in out:
        assert len(line) <= nmea.MAX_SENTENCE_LEN and b"nan" not in line.lower() and b"inf" not in line.lower()
        assert nmea_scan.match(line, 0, len(line))[0] == nmea_scan.OK
        m = parse(line)
        if m.msgID in ("HDT", "THS") and (m.msgID == "HDT" or m.mi != "V"):
            heading = m.headingT if m.msgID == "HDT" else m.headt
            assert 0.0 <= heading < 360.0
            field = line.split(b",")[1]
            assert (b"." in field) == (decimals > 0) and len(field.partition(b".")[2]) == decimals
    assert any(b"THS," in line for line in out)


# ---- rate gate --------------------------------------------------------------------------------

def due_times(rate_hz, t_ns):
    gate = nmea.RateGate(rate_hz)
    return [t for t in t_ns if gate.due(t)]


@pytest.mark.parametrize("input_hz, rate_hz", [(265.0, 10.0), (26.5, 10.0), (265.0, 50.0), (265.0, 1.0)])
def test_rate_gate_keeps_rate_and_phase(input_hz, rate_hz):
    dt = 1e9 / input_hz
    t = [int(round(1e9 + k * dt)) for k in range(int(20 * input_hz))]   # 20 s of samples
    out = due_times(rate_hz, t)
    assert abs(len(out) - 20 * rate_hz) <= 1
    gaps = [b - a for a, b in zip(out, out[1:])]
    period = 1e9 / rate_hz
    assert all(period - dt - 1 <= g <= period + dt + 1 for g in gaps)


def test_rate_gate_after_gap_and_step_back():
    gate = nmea.RateGate(10.0)
    assert gate.due(0) and not gate.due(50_000_000) and gate.due(100_000_000)
    assert gate.due(5_000_000_000)                       # after a 5 s gap: at once
    assert not gate.due(5_050_000_000) and gate.due(5_100_000_000)
    assert gate.due(1_000_000_000)                       # time stepped back: restart
    assert not gate.due(1_050_000_000)


# ---- writer -----------------------------------------------------------------------------------

def cfg(port="loop://", **kw):
    return NmeaConfig(port=port, **kw)


def payloads(n, rate_hz=10.0, t0_ns=1_000_000_000, yaw0=100.0, source="gnss_fixed"):
    """One payload per output period, so every one is due."""
    step = int(round(1e9 / rate_hz))
    return [{"t_mono_ns": t0_ns + k * step, "yaw_deg": (yaw0 + 0.37 * k) % 360.0, "source": source, "seq": k}
            for k in range(n)]


def wait_for(cond, what, timeout_s=10.0):
    """Poll until cond() (a guard against hanging, not a timing assertion)."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


@pytest.fixture
def writers():
    made = []

    def make(config, **kw):
        w = nmea.NmeaWriter(config, backoff_s=(0.01, 0.05), **kw)
        made.append(w)
        return w

    yield make
    for w in made:
        w.stop()
        w.join(5.0)


def test_loop_url_read_back_with_pyserial(writers):
    ports = []

    def open_port(url, **kw):
        ports.append(serial.serial_for_url(url, **kw))
        return ports[-1]

    w = writers(cfg("loop://", sentences=["HDT", "THS"]), open_port=open_port)
    w.start()
    wait_for(lambda: w.state == "open", "port open")
    ps = payloads(20)
    data = b""
    for k, p in enumerate(ps):
        w.publish(p)
        wait_for(lambda: w.counters["sentences"] == 2 * k + 2, "cycle written")
        data += ports[0].read(4096)          # loop:// counts unread bytes as the port's backlog
    lines = data.splitlines(keepends=True)
    assert [parse(line).headingT for line in lines[0::2]] == [round(p["yaw_deg"], 2) for p in ps]
    assert all(parse(line).mi == "A" for line in lines[1::2])
    st_ = w.status()
    assert (st_["state"], st_["cycles"], st_["dropped"], st_["errors"], st_["opens"]) == ("open", 20, 0, 0, 1)


@pytest.fixture
def pty():
    m, s = os.openpty()
    tty.setraw(m)
    tty.setraw(s)
    yield m, os.ttyname(s), s
    for fd in (m, s):
        try:
            os.close(fd)
        except OSError:
            pass


def read_lines(fd, n, timeout_s=10.0):
    buf = b""
    end = time.monotonic() + timeout_s
    while buf.count(b"\n") < n and time.monotonic() < end:
        if select.select([fd], [], [], 0.05)[0]:
            buf += os.read(fd, 4096)
    return buf.splitlines(keepends=True)


def test_pty_end_to_end_265hz_input(pty, writers):
    master, path, _ = pty
    w = writers(cfg(path, baudrate=38400, sentences=["HDT", "THS", "ROT", "PSAT,HPR"], rate_hz=10.0,
                    decimals=3, talker="HE"))
    w.start()
    wait_for(lambda: w.state == "open", "pty open")
    dt_ns = int(1e9 / 265)
    n_in = 265 * 2                                                      # 2 s of 265 Hz outputs
    sent = []
    for k in range(n_in):
        p = {"t_mono_ns": 10**9 + k * dt_ns, "yaw_deg": (350.0 + 0.1 * k) % 360.0, "source": "inertial_gyro",
             "yaw_rate_dps": 26.5, "pitch_deg": -1.5, "seq": k + 1}
        before = w.counters["dropped"] + w.status()["queued"] + w.counters["cycles"]
        w.publish(p)
        if w.counters["dropped"] + w.status()["queued"] + w.counters["cycles"] > before:
            sent.append(p)
        wait_for(lambda: w.status()["queued"] == 0, "queue drained")
    assert len(sent) == 20                                              # 10 Hz of sample time
    lines = read_lines(master, 4 * len(sent))
    assert len(lines) == 4 * len(sent) and w.counters["sentences"] == 4 * len(sent)
    for k, p in enumerate(sent):
        hdt, ths, rot, hpr = (parse(line) for line in lines[4 * k:4 * k + 4])
        assert (hdt.msgID, ths.msgID, rot.msgID, hpr.talker + hpr.msgID) == ("HDT", "THS", "ROT", "PSAT")
        assert hdt.talker == ths.talker == rot.talker == "HE"
        assert hdt.headingT == ths.headt == round(p["yaw_deg"], 3) and ths.mi == "E"
        assert (rot.rot, rot.valid) == (1590.0, "A")
        assert lines[4 * k + 3].startswith(b"$PSAT,HPR,,%.3f,-1.500,,G*" % p["yaw_deg"])
    assert any(p["yaw_deg"] < 10 for p in sent) and any(p["yaw_deg"] > 350 for p in sent)   # wrapped


class StuckPort:
    """A port whose write blocks until released (a stuck line, no write timeout)."""

    def __init__(self):
        self.entered, self.release, self.written = threading.Event(), threading.Event(), []

    def write(self, data):
        self.entered.set()
        self.release.wait()
        self.written.append(data)
        return len(data)

    def close(self):
        self.release.set()


@pytest.mark.timeout(60)                 # a blocking publish() fails here instead of hanging
def test_full_port_never_blocks_the_caller(writers):
    port = StuckPort()
    w = writers(cfg(), open_port=lambda *a, **k: port)
    w.start()
    wait_for(lambda: w.state == "open", "open")
    ps = payloads(1000)
    w.publish(ps[0])
    wait_for(port.entered.is_set, "writer inside write()")            # cycle 0 in flight
    returned = 0
    for p in ps[1:]:
        w.publish(p)
        returned += 1
    queued = w.status()["queued"]
    assert returned == 999 and queued == w._queue_cycles == 5
    assert w.counters["dropped"] == 2 * (999 - queued)                 # oldest dropped, counted
    port.release.set()
    wait_for(lambda: w.counters["cycles"] == 1 + queued, "queue written after release")
    kept = [parse(d.splitlines()[0]).headingT for d in port.written]
    assert kept == [round(p["yaw_deg"], 2) for p in [ps[0]] + ps[-queued:]]   # the freshest were kept


class BackloggedPort:
    out_waiting = 10_000             # a stuck flow control line: the UART buffer does not drain

    def __init__(self):
        self.writes = 0

    def write(self, data):
        self.writes += 1
        return len(data)

    def close(self):
        pass


def test_port_backlog_drops_instead_of_queueing_stale_heading(writers):
    port = BackloggedPort()
    w = writers(cfg(), open_port=lambda *a, **k: port)
    w.start()
    wait_for(lambda: w.state == "open", "open")
    for p in payloads(10):
        w.publish(p)
        wait_for(lambda: w.status()["queued"] == 0, "queue drained")
    wait_for(lambda: w.counters["port_full"] == 10, "10 cycles refused")
    assert port.writes == 0 and w.counters["dropped"] == 20 and w.counters["cycles"] == 0


def test_pty_nobody_reading_write_timeouts_counted(pty, writers):
    _, path, _ = pty
    w = writers(cfg(path, baudrate=115200, rate_hz=50.0), write_timeout_s=0.02)
    w.start()
    wait_for(lambda: w.state == "open", "open")
    k = 0
    while w.counters["write_timeouts"] == 0:                           # the pty buffer fills up
        for p in payloads(50, rate_hz=50.0, t0_ns=10**9 + k * 10**9):
            w.publish(p)
        k += 1
        assert k < 2000, "the pty never filled"
        time.sleep(0.001)
    st_ = w.status()
    assert st_["state"] == "open" and st_["errors"] == 0 and st_["dropped"] > 0


def test_vanished_pty_backoff_and_reconnect(tmp_path, writers):
    link = tmp_path / "nmea"
    m1, s1 = os.openpty()
    tty.setraw(s1)
    link.symlink_to(os.ttyname(s1))
    w = writers(cfg(str(link)))
    w.start()
    wait_for(lambda: w.state == "open", "open")
    ps = iter(payloads(100_000))
    w.publish(next(ps))
    assert len(read_lines(m1, 2)) == 2
    os.close(m1)                                                        # the adapter is unplugged
    os.close(s1)
    link.unlink()
    calls = 0

    def publish_until(cond):
        nonlocal calls
        end = time.monotonic() + 10
        while not cond():
            w.publish(next(ps))
            calls += 1
            assert time.monotonic() < end, w.status()
            time.sleep(0.002)

    publish_until(lambda: w.counters["errors"] == 1 and w.counters["open_failures"] >= 2)
    st_ = w.status()
    assert st_["state"] in ("backoff", "connecting") and st_["last_error"].startswith("open:")
    assert st_["dropped"] > 0
    m2, s2 = os.openpty()                                               # plugged in again
    tty.setraw(m2)
    tty.setraw(s2)
    link.symlink_to(os.ttyname(s2))
    try:
        publish_until(lambda: w.state == "open")
        publish_until(lambda: w.counters["sentences"] >= 4)
        lines = read_lines(m2, 2)
        assert len(lines) >= 2 and all(parse(line) for line in lines[:2])
        assert w.counters["opens"] == 2
    finally:
        os.close(m2)
        os.close(s2)


def test_stop_with_missing_port(writers):
    w = writers(cfg("/dev/does-not-exist-nmea"))
    w.start()
    wait_for(lambda: w.counters["open_failures"] >= 1, "open failure")
    w.publish(payloads(1)[0])
    assert w.counters["dropped"] == 2 and w.state in ("backoff", "connecting")
    w.stop()
    w.join(5.0)
    assert w.state == "stopped"


def test_absurd_field_is_rejected_and_counted(writers):
    w = writers(cfg(sentences=["PSAT,HPR"]))
    w.publish({"t_mono_ns": 0, "yaw_deg": 1.0, "source": "gnss_fixed", "pitch_deg": 1e70})
    assert w.counters["rejected"] == 1


# ---- configuration ----------------------------------------------------------------------------

def test_config_defaults_and_toml():
    c = from_dict({"nmea": {"port": "/dev/ttyUSB1"}}, "f.toml").nmea
    assert (c.baudrate, c.talker, c.sentences, c.rate_hz, c.decimals, c.simulated) == \
        (4800, "GP", ["HDT", "THS"], 10.0, 2, False)
    assert from_dict({}, "f.toml").nmea is None


@pytest.mark.parametrize("table, key", [
    ({"port": ""}, "nmea.port"),
    ({"port": "x", "baudrate": 4801}, "nmea.baudrate"),
    ({"port": "x", "talker": "G1"}, "nmea.talker"),
    ({"port": "x", "talker": "gp"}, "nmea.talker"),
    ({"port": "x", "talker": "GPS"}, "nmea.talker"),
    ({"port": "x", "sentences": []}, "nmea.sentences"),
    ({"port": "x", "sentences": ["HDT", "HDT"]}, "nmea.sentences"),
    ({"port": "x", "sentences": ["HDG"]}, "nmea.sentences[0]"),
    ({"port": "x", "rate_hz": 0.5}, "nmea.rate_hz"),
    ({"port": "x", "rate_hz": 51}, "nmea.rate_hz"),
    ({"port": "x", "decimals": 5}, "nmea.decimals"),
    ({"port": "x", "decimals": 1.5}, "nmea.decimals"),
    ({"port": "x", "colour": "red"}, "nmea.colour"),
    ({"baudrate": 4800}, "nmea.port"),
    # 4800 baud carries 480 B/s: HDT + THS + ROT at 10 Hz need 630 B/s
    ({"port": "x", "sentences": ["HDT", "THS", "ROT"]}, "nmea.baudrate"),
])
def test_config_rejects(table, key):
    with pytest.raises(ConfigError) as e:
        from_dict({"nmea": table}, "f.toml")
    assert e.value.key == key


def test_baudrate_budget():
    # worst-case sentence lengths at 2 decimals: HDT 20, THS 20, ROT 23 ("-19200.00"), PSAT,HPR 48 bytes
    assert nmea.max_cycle_bytes(["HDT", "THS"], 2) == 40
    assert nmea.max_cycle_bytes(nmea.SENTENCES, 2) == 111
    NmeaConfig(port="x", sentences=["HDT", "THS"], rate_hz=12.0)             # 480 B/s: just fits
    with pytest.raises(Exception):
        NmeaConfig(port="x", sentences=["HDT", "THS"], rate_hz=12.5)
    NmeaConfig(port="x", baudrate=38400, sentences=list(nmea.SENTENCES), rate_hz=20.0)


@pytest.mark.parametrize("name", ["compass.toml", "sim.toml"])
def test_config_example_uncommented_is_valid(name):
    text = (REPO / "config" / name).read_text().splitlines()
    start = text.index("# [nmea]")
    block = []
    for line in text[start + 1:]:
        if not (line.startswith("# ") and "=" in line):
            break
        block.append(line[2:])
    table = tomllib.loads("\n".join(block))
    assert table["port"]
    build(NmeaConfig, table, name, "nmea")


# ---- the daemon -------------------------------------------------------------------------------

DAEMON_SCENARIO = """
source = "yaw_profile"
[scenario]
name = "nmea"
duration_s = 0.0
seed = 5
initial_yaw_deg = 30.0
repeat = true
[ports]
imu = "{imu}"
[[profile]]
duration_s = 1.0
yaw_rate_dps = 0.0
[[profile]]
duration_s = 2.0
yaw_rate_dps = -40.0
"""


def test_daemon_publishes_nmea_on_a_pty(tmp_path, free_port, write_config, compass, pty):
    """`compass sim` + `compass run` with [nmea] on a pty: every heading sent is one of the
    published attitude payloads' (rounded), 10 per second of sample time, THS mode S; the status
    carries the writer's counters."""
    import json
    import signal

    from service.config import ZenohConfig
    from service.zenoh_io import client_session

    master, path, _ = pty
    imu = tmp_path / "imu"
    scen = tmp_path / "scenario.toml"
    scen.write_text(DAEMON_SCENARIO.format(imu=imu))
    zport = free_port()
    cfg_path = write_config(str(imu), zport, extra=f"""
        [nmea]
        port = "{path}"
        baudrate = 9600
        talker = "HE"
        simulated = true
        """)
    sim = compass("sim", "--scenario", scen)
    for line in sim.stdout:
        if line.strip() == "ready":
            break
    daemon = compass("run", "--config", cfg_path, "--json")
    att_lines = []                                     # drain stdout, or the pipe stalls the loop
    drain = threading.Thread(target=lambda: att_lines.extend(daemon.stdout), daemon=True)
    drain.start()
    statuses = []
    session = client_session(ZenohConfig(listen=[f"tcp/127.0.0.1:{zport}"]))
    sub = session.declare_subscriber("compass/test/status", lambda s: statuses.append(s.payload.to_string()))
    buf = b""
    try:
        end = time.monotonic() + 60
        while buf.count(b"\n") < 2 * 40 or len(statuses) < 2:           # 4 s of 10 Hz output
            assert time.monotonic() < end and daemon.poll() is None, daemon.stderr.read() if daemon.poll() else ""
            if select.select([master], [], [], 0.05)[0]:
                buf += os.read(master, 4096)
    finally:
        sub.undeclare()
        session.close()
    daemon.send_signal(signal.SIGTERM)
    daemon.wait(timeout=20)
    drain.join(10)
    err = daemon.stderr.read()
    sim.send_signal(signal.SIGTERM)
    sim.wait(timeout=10)
    assert daemon.returncode == 0, err
    while select.select([master], [], [], 0.2)[0]:
        buf += os.read(master, 4096)

    lines = buf.splitlines(keepends=True)
    lines = lines[:len(lines) // 2 * 2]
    msgs = [parse(line) for line in lines]                             # checksums verified
    assert [m.msgID for m in msgs] == ["HDT", "THS"] * (len(msgs) // 2)
    headings = [m.headingT for m in msgs[0::2]]
    assert headings == [m.headt for m in msgs[1::2]] and all(m.mi == "S" for m in msgs[1::2])
    att = [json.loads(line) for line in att_lines]
    rounded = [round(a["yaw_deg"] % 360.0, 2) % 360.0 for a in att]
    k = 0
    for h in headings:                                                # in order, a subsequence
        k = rounded.index(h, k) + 1
    span_s = (att[-1]["t_mono_ns"] - att[0]["t_mono_ns"]) * 1e-9
    assert abs(len(headings) - 10 * span_s) <= 3
    assert max(headings) - min(headings) > 20                          # it turned
    st_ = json.loads(statuses[-1])["nmea"]
    assert st_["state"] == "open" and st_["url"] == path and st_["sentences"] > 0
    assert st_["errors"] == 0 and st_["rejected"] == 0
