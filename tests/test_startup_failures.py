"""Start-up fails in one line: `compass run` as a process, each failure before READY on its own.
Every one exits 2 with one last line on stderr that names the file and the key (or the port)
and the cause, and no traceback (under systemd's Restart=on-failure a traceback and exit 1 was a
crash loop). A state file that parses and has the right checksum but content the estimator cannot
take (``magcal`` null, a string, a list) is not a failure: the daemon starts, its status says
why the file was ignored, and the next save replaces the file."""

from __future__ import annotations

import json
import socket
import textwrap

import pytest

from procs import Subscription, sigterm
from service.config import load
from service.state_store import StateStore, sensor_fingerprint


def _fail(compass, cfg_path) -> str:
    p = compass("run", "--config", cfg_path)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 2, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines and lines[-1].startswith("compass run: "), err
    return lines[-1]


def test_a_recorder_directory_that_cannot_be_created(tmp_path, free_port, write_config, compass):
    (tmp_path / "a_file").write_text("")
    cfg = write_config("/dev/null/imu", free_port())
    text = cfg.read_text().replace(f'dir = "{tmp_path / "rec"}"', f'dir = "{tmp_path / "a_file" / "rec"}"')
    cfg.write_text(text)
    line = _fail(compass, cfg)
    assert f"{cfg}: recorder.dir:" in line and "a_file/rec" in line and "Not a directory" in line


def test_the_zenoh_port_already_in_use(tmp_path, free_port, write_config, compass):
    port = free_port()
    cfg = write_config("/dev/null/imu", port)
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        line = _fail(compass, cfg)
    assert f"{cfg}: zenoh.listen:" in line and f"tcp/127.0.0.1:{port}" in line and "in use" in line
    assert ".rs:" not in line                     # zenoh's Rust source locations stripped


@pytest.mark.parametrize("endpoint", ["tcp/127.0.0.1:99999", "tcp/127.0.0.1", "tcp/127.0.0.1:x"])
def test_a_zenoh_endpoint_zenoh_cannot_parse(tmp_path, free_port, write_config, compass, endpoint):
    cfg = write_config("/dev/null/imu", free_port())
    cfg.write_text(cfg.read_text().replace(f'listen = ["tcp/127.0.0.1:', f'listen = ["{endpoint}", "tcp/127.0.0.1:'))
    line = _fail(compass, cfg)
    assert f"{cfg}: zenoh.listen:" in line and repr(endpoint) in line


def test_a_configuration_that_is_not_utf8(tmp_path, compass):
    cfg = tmp_path / "compass.toml"
    cfg.write_bytes(b'device_id = "\xff"\n')
    assert "(file): a UTF-8 TOML file" in _fail(compass, cfg)


def test_two_ports_on_one_device(tmp_path, free_port, write_config, compass):
    cfg = write_config(str(tmp_path / "tty"), free_port(), extra=textwrap.dedent(f"""\
        [gnss.a]
        type = "ubx"
        port = "{tmp_path / 'tty'}"
        [gnss.b]
        type = "ubx"
        port = "{tmp_path / 'tty_b'}"
        """))
    line = _fail(compass, cfg)
    assert f"{cfg}: gnss.a.port: a port of its own" in line and "imu.port" in line


@pytest.mark.parametrize("magcal", [None, "calibrated", [1, 2]])
def test_a_state_file_with_unusable_content_is_ignored_and_replaced(tmp_path, free_port, write_config,
                                                                     compass, magcal):
    zport = free_port()
    cfg = write_config(str(tmp_path / "imu"), zport, extra=textwrap.dedent(f"""\
        [gnss.a]
        type = "ubx"
        port = "{tmp_path / 'gnss_a'}"
        [gnss.b]
        type = "ubx"
        port = "{tmp_path / 'gnss_b'}"
        """))
    cfg.write_text(cfg.read_text().replace("[state]\n", "[state]\nsave_period_s = 1.0\n"))
    c = load(cfg)
    store = StateStore(c.state.dir, sensor_fingerprint(c))
    assert store.save({"magcal": magcal, "gyro_bias_rps": [0.0, 0.0, 0.001]})
    with Subscription(zport, "compass/test/status") as sub:
        daemon = compass("run", "--config", cfg)
        got = sub.wait(lambda s: [m for m in s["status"] if m["state"]["saves"] >= 1], 90)
    assert daemon.poll() is None, daemon.stderr.read()
    assert sigterm(daemon) == [0]
    assert got, "no status after a save"
    st = got[-1]["state"]
    assert st["loaded"].startswith("invalid content (") and st["restore_note"] == ""
    saved = json.loads((tmp_path / "state" / "state.json").read_text())
    assert isinstance(saved["payload"]["magcal"], dict)          # replaced by a good one
    assert store.load().reason == "ok"
