"""Repository-wide rules that a fresh clone and CI depend on.

* No absolute paths to this workplace: CI runs in a fresh clone elsewhere, with ``shared/``
  beside it (``analysis.shared_data``).
* Loopback only: no code or configuration names a zenoh endpoint on all interfaces, a
  multicast group, or multicast scouting switched on.
"""

import re
import subprocess
from pathlib import Path

import pytest

import mutation_probe as probe

ROOT = Path(__file__).resolve().parents[1]


def _tracked(*patterns):
    try:
        out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [ROOT / p for p in out.split() if (ROOT / p).is_file()]


SELF = Path(__file__).resolve()


def test_no_absolute_workplace_paths():
    bad = []
    for f in _tracked("*.py", "*.toml", "Makefile", ".ci/*", "systemd/*"):
        if f.resolve() == SELF:
            continue
        for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            if re.search(r"""["'(]/work/""", line):
                bad.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "absolute /work paths (use analysis.shared_data.real_data):\n" + "\n".join(bad)


# (written with groups so that this file does not match the repository-wide greps itself)
NON_LOOPBACK = re.compile(r"tcp/(0\.){3}0|tcp/\[::\]|udp/|udp_multi(cast)|22[4]\.0\.0\.|239\.\d+\.\d+\.\d+")


def test_loopback_only_endpoints():
    bad = []
    for f in _tracked("*.py", "*.toml", "*.json5", "systemd/*"):
        if f.resolve() == SELF:
            continue
        for i, line in enumerate(f.read_text(errors="replace").splitlines(), 1):
            if "hygiene: refused example" in line:   # a test that shows the value is refused
                continue
            code = line.split("#", 1)[0] if f.suffix in (".py", ".toml") else line
            if NON_LOOPBACK.search(code):
                bad.append(f"{f.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "non-loopback or multicast endpoints:\n" + "\n".join(bad)


def test_zenoh_session_config_is_loopback_without_scouting():
    from service.zenoh_io import session_config
    conf = session_config("peer", listen=["tcp/127.0.0.1:17999"], connect=[])
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("listen/endpoints") == '["tcp/127.0.0.1:17999"]'
    assert conf.get_json("transport/shared_memory/enabled") == "false"


def test_checksum_lines_keep_their_marker():
    """tests/mutation_probe.py disables every checksum / CRC comparison marked '# checksum-check'
    and needs the fuzz tests to fail: each frame parser keeps at least one marked line, and each
    marked line holds exactly one ``==`` / ``!=`` comparison it can make always-pass."""
    marks = probe.marked_lines()
    assert probe.check_required(marks) == []
    for path, line, _ in marks:
        m = probe.mutant_of(probe.ROOT, path, line)
        assert m.after != m.before and m.after.count("True") + m.after.count("False") > \
            m.before.count("True") + m.before.count("False"), m
