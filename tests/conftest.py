"""Shared helpers for tests that start `compass` processes: free loopback ports, configs."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port():
    return free_loopback_port


def config_file(d: Path, imu_port: str, zenoh_port: int, extra: str = "", device_id: str = "test") -> Path:
    """D/compass.toml: a daemon config on IMU_PORT, listening on ZENOH_PORT, recorder and state in
    D, plus EXTRA."""
    path = d / "compass.toml"
    path.write_text(textwrap.dedent(f"""\
        device_id = "{device_id}"
        [zenoh]
        listen = ["tcp/127.0.0.1:{zenoh_port}"]
        [imu]
        port = "{imu_port}"
        setup = "leveled"
        [recorder]
        dir = "{d / 'rec'}"
        [state]
        dir = "{d / 'state'}"
        """) + textwrap.dedent(extra))
    return path


@pytest.fixture
def write_config(tmp_path):
    """write_config(imu_port, zenoh_port, extra="") -> path of a daemon config under tmp_path."""

    def write(imu_port: str, zenoh_port: int, extra: str = "", device_id: str = "test") -> Path:
        return config_file(tmp_path, imu_port, zenoh_port, extra, device_id)

    return write


def _starter(procs: list):
    def start(*args, env=None, **kw):
        full_env = dict(os.environ)
        full_env.pop("NOTIFY_SOCKET", None)
        full_env.pop("WATCHDOG_USEC", None)
        full_env.update(env or {})
        kw.setdefault("stdout", subprocess.PIPE)
        kw.setdefault("stderr", subprocess.PIPE)
        p = subprocess.Popen([sys.executable, "-m", "service.cli", *map(str, args)], cwd=REPO,
                             env=full_env, text=True, **kw)
        procs.append(p)
        return p

    return start


def _kill(procs: list) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()


@pytest.fixture
def compass():
    """compass(*args, env=None, **popen_kw) -> Popen of `python -m service.cli ARGS`; killed at teardown."""
    procs = []
    yield _starter(procs)
    _kill(procs)


@pytest.fixture(scope="module")
def compass_module():
    """As ``compass``, for a module-scoped fixture (one run that several tests judge)."""
    procs = []
    yield _starter(procs)
    _kill(procs)
