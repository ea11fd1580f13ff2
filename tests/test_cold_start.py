"""Cold start: a daemon that opens its ports after the receivers started fixes at once, because
it polls the u-blox 8 receivers' stored ephemerides (UBX-AID-EPH) instead of waiting up to 30 s
for the broadcast subframes 1-3 of every satellite.

`compass sim` (world source, two simulated u-blox 8 receivers, no start-up ephemeris burst)
runs for a while before `compass run` starts, as in the field. Checked by content, not by
wall-clock time: the first or second paired epoch the daemon publishes has double differences
of >= 5 satellites (the first epochs after the ports open can precede the AID-EPH answers), the
first fixed epoch is within 3 epochs (GPS time) of the first paired epoch, both receivers
answered the poll (``aid_eph`` counters). The subscriber connects within 0.1 s of the daemon
listening (``procs.client``), so it sees the daemon's first paired epoch.
The wall-clock times (daemon start and ports open -> first ``gnss_fixed`` heading) are printed
(docs/fusion.md)."""

import json
import signal
import textwrap
import threading
import time

from procs import client

SCENARIO = """\
source = "world"
[scenario]
name = "cold-start"
duration_s = 0.0
seed = 5
start_gpst = "2024-06-24T09:40:03"
[trajectory]
kind = "static"
yaw0_deg = 75.0
[gnss]
baseline_m = 0.20
ephemeris_at_start = false
[gnss.a]
type = "ubx"
ubx_generation = "8"
[gnss.b]
type = "ubx"
ubx_generation = "8"
[imu]
setup = "leveled"
[ports]
imu = "{d}/imu"
gnss_a = "{d}/gnss_a"
gnss_b = "{d}/gnss_b"
"""


def test_daemon_fixes_from_polled_ephemerides(tmp_path, free_port, write_config, compass):
    scen = tmp_path / "scenario.toml"
    scen.write_text(SCENARIO.format(d=tmp_path))
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=textwrap.dedent(f"""\
        [gnss.a]
        type = "ubx"
        port = "{tmp_path / 'gnss_a'}"
        [gnss.b]
        type = "ubx"
        port = "{tmp_path / 'gnss_b'}"
        [gnss_dd]
        sigma_phase_cyc = 0.012
        sigma_code_m = 0.77
        [fusion]
        baseline_length_m = 0.20
        gnss_latency_s = 0.075
        """))
    got = {"fix": [], "attitude": [], "status": []}
    lock = threading.Lock()
    t = {}

    def on_sample(s):
        kind = str(s.key_expr).rsplit("/", 1)[-1]
        msg = json.loads(s.payload.to_string())
        with lock:
            got[kind].append(msg)
            if kind == "attitude" and msg["source"] == "gnss_fixed":
                t.setdefault("heading", time.monotonic())

    session = client(zport)                 # connects within 0.1 s of the daemon listening
    sub = session.declare_subscriber("compass/test/**", on_sample)
    sim = compass("sim", "--scenario", scen)
    for line in sim.stdout:
        if line.strip() == "ready":
            break
    time.sleep(3.0)                         # the receivers are running before the daemon starts
    t["start"] = time.monotonic()
    daemon = compass("run", "--config", cfg)

    def watch_log():
        for line in daemon.stderr:
            if "running: device" in line:
                t.setdefault("open", time.monotonic())

    threading.Thread(target=watch_log, daemon=True).start()
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end:
            with lock:
                if sum(f["state"] == "fixed" for f in got["fix"]) >= 3 and len(got["status"]) >= 2:
                    break
            time.sleep(0.1)
    finally:
        sub.undeclare()
        session.close()
    assert daemon.poll() is None
    daemon.send_signal(signal.SIGTERM)
    sim.send_signal(signal.SIGTERM)
    assert daemon.wait(timeout=10) == 0
    assert sim.wait(timeout=10) == 0

    fixes = got["fix"]
    fixed = [f for f in fixes if f["state"] == "fixed"]
    assert len(fixed) >= 3, [f["reason"] for f in fixes]
    print(f"\ncold start: first gnss_fixed heading {t['heading'] - t['start']:.1f} s after the daemon "
          f"started, {t['heading'] - t['open']:.1f} s after it opened its ports; paired epochs before "
          f"the first fix: {fixes.index(fixed[0])}")
    # the AID-EPH answers arrive right after the configuration, so the daemon's first paired epoch
    # or the next has orbits for >= 5 satellites (the broadcast subframes would take 18-30
    # epochs), and the fix follows within 3 epochs of the first paired epoch
    with_dd = [f for f in fixes if f["satellites"] >= 5]
    assert with_dd and with_dd[0]["gps_tow_s"] - fixes[0]["gps_tow_s"] <= 1.5, [f["reason"] for f in fixes[:3]]
    assert fixed[0]["gps_tow_s"] - fixes[0]["gps_tow_s"] <= 3.0
    st = got["status"][-1]
    for port in ("gnss_a", "gnss_b"):
        c = st["ports"][port]
        assert c["config_ok"] == 1 and c["config_naks"] == 1           # u-blox 8: VALSET refused
        assert c["aid_eph"] >= 5 and c["aid_eph"] + c["aid_eph_empty"] == 32
        assert c["aid_eph_bad"] == 0
