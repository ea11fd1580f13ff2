"""Mutation probe: do the fuzz tests fail when a checksum or CRC check is disabled?

Every line of ``drivers/`` that carries the marker ``# checksum-check`` holds one checksum or
CRC comparison (``==`` or ``!=``) of a frame parser. For each such line the probe makes a
temporary copy of the repository, replaces that comparison by the constant that lets every
frame pass (``a == b`` -> ``True``, ``a != b`` -> ``False``), runs the fuzz tests there and
reports the mutant killed (some test failed) or survived. It first runs the same tests on an
unmutated copy, which must pass, and it refuses to run when a parser module of
:data:`REQUIRED` has no marked line (the marker got lost in a refactoring) or a marked line
has no single ``==`` / ``!=`` comparison.

Keep the marker on the comparison line when moving a check; a new parser's checks get it too.

    .venv/bin/python tests/mutation_probe.py              # all marked lines, the fuzz tests
    .venv/bin/python tests/mutation_probe.py --tests tests/test_ubx.py --only ubx

Exit status 0 only when the baseline passes and every mutant is killed.
"""

from __future__ import annotations

import argparse
import ast
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MARKER = "# checksum-check"
SEARCH = "drivers"
# parser -> the module (a .py file or a package directory) that must hold at least one marked line
REQUIRED = {"UBX": "drivers/gnss/ubx", "Ashtech": "drivers/gnss/ashtech",
            "NMEA sentences": "drivers/gnss/nmea_scan", "RTCM3 frames": "drivers/gnss/rtcm3_scan",
            "IMU bridge": "drivers/imu/bridge", "GPS/QZSS LNAV parity": "drivers/gnss/lnav",
            "Galileo I/NAV CRC": "drivers/gnss/galileo_inav", "BeiDou D1/D2 BCH": "drivers/gnss/beidou_d1d2",
            "BeiDou B-CNAV1 CRC": "drivers/gnss/beidou_cnav1"}
FUZZ_TESTS = ("tests/test_gnss_fuzz.py", "tests/test_imu_fuzz.py", "tests/test_rtcm3.py")


@dataclass(frozen=True)
class Mutant:
    path: str          # relative to the repository
    line: int          # 1-based
    before: str        # the line's code
    after: str         # the mutated line


def marked_lines(root: Path = ROOT) -> list[tuple[str, int, str]]:
    """(relative path, line number, line) of every marked line under drivers/."""
    out = []
    for f in sorted((root / SEARCH).rglob("*.py")):
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if MARKER in line:
                out.append((f.relative_to(root).as_posix(), i, line))
    return out


def mutant_of(root: Path, path: str, line: int) -> Mutant:
    """The always-pass mutant of the one ``==`` / ``!=`` comparison on ``path:line``."""
    src = (root / path).read_text()
    lines = src.splitlines(keepends=True)
    found = [n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Compare)
             and n.lineno == n.end_lineno == line and len(n.ops) == 1
             and isinstance(n.ops[0], (ast.Eq, ast.NotEq))]
    if len(found) != 1:
        raise ValueError(f"{path}:{line}: {len(found)} ==/!= comparisons on the marked line, expected 1")
    node = found[0]
    raw = lines[line - 1].encode()                  # ast column offsets count UTF-8 bytes
    const = b"True" if isinstance(node.ops[0], ast.Eq) else b"False"
    new = (raw[:node.col_offset] + const + raw[node.end_col_offset:]).decode()
    return Mutant(path, line, lines[line - 1].split(MARKER)[0].strip(), new.split(MARKER)[0].strip())


def check_required(marks) -> list[str]:
    """What is missing: a parser of :data:`REQUIRED` whose module has no marked line."""
    return [f"{name}: no line marked {MARKER!r} in {where}(.py)" for name, where in REQUIRED.items()
            if not any(p == where + ".py" or p.startswith(where + "/") for p, _, _ in marks)]


def copy_tree(dest: Path) -> None:
    """The repository's tracked and untracked (not ignored) files, as they are on disk."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT,
                           capture_output=True, check=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    # the data beside the repository (analysis.shared_data: ../shared)
    shared = ROOT.parent / "shared"
    if shared.exists() and not (dest.parent / "shared").exists():
        (dest.parent / "shared").symlink_to(shared.resolve())


def run_tests(tree: Path, tests: list[str], timeout_s: float) -> tuple[bool, list[str], float]:
    """(passed, failed test ids, seconds) of pytest in ``tree`` (fresh hypothesis database)."""
    shutil.rmtree(tree / ".hypothesis", ignore_errors=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rf", "-p", "no:cacheprovider", *tests],
                       cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
    failed = re.findall(r"^FAILED (\S+)", r.stdout, re.M)
    if r.returncode not in (0, 1) and not failed:
        failed = [f"pytest exit {r.returncode}: {(r.stdout + r.stderr).strip().splitlines()[-1:]}"]
    return r.returncode == 0, failed, time.monotonic() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tests", nargs="+", default=list(FUZZ_TESTS), help="test files to run per mutant")
    ap.add_argument("--only", help="only marked lines whose path contains this text")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test run")
    args = ap.parse_args(argv)

    marks = marked_lines()
    missing = check_required(marks)
    if missing:
        print("\n".join(missing))
        return 2
    if args.only:
        marks = [m for m in marks if args.only in m[0]]
    mutants = [mutant_of(ROOT, p, i) for p, i, _ in marks]
    print(f"mutation probe: {len(mutants)} lines marked {MARKER!r} under {SEARCH}/, each comparison "
          f"made always-pass; tests: {' '.join(args.tests)}")
    with tempfile.TemporaryDirectory(prefix="mutation_probe_") as tmp:
        tree = Path(tmp) / "repo"
        copy_tree(tree)
        ok, failed, dt = run_tests(tree, args.tests, args.timeout)
        print(f"baseline (no mutation): {'passed' if ok else 'FAILED ' + ', '.join(failed)} in {dt:.1f} s")
        if not ok:
            return 2
        survived = 0
        for m in mutants:
            f = tree / m.path
            original = f.read_text()
            lines = original.splitlines(keepends=True)
            lines[m.line - 1] = lines[m.line - 1].replace(m.before, m.after, 1)
            f.write_text("".join(lines))
            try:
                ok, failed, dt = run_tests(tree, args.tests, args.timeout)
            finally:
                f.write_text(original)
            survived += ok
            print(f"{m.path}:{m.line}\n    {m.before}\n -> {m.after}\n    "
                  + (f"SURVIVED ({dt:.1f} s)" if ok else f"killed in {dt:.1f} s by {', '.join(failed)}"))
        print(f"{len(mutants) - survived} of {len(mutants)} mutants killed, {survived} survived")
    return 0 if survived == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
