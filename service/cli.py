"""The ``compass`` command line.

Each subcommand lives in its own module, imported only when it is used, so ``compass listen``
does not pay for numba and a broken optional piece breaks only its own subcommand. A module
provides ``add_arguments(parser)`` and ``main(args) -> int`` (the exit status).

The commands are registered as entry points of the group ``compass.commands`` in
pyproject.toml (name = module), in the manner of python-can's ``can.interface``: the dispatcher
names no module, so the service layer does not reach up into ``sim`` or ``analysis`` (DESIGN.md's
layering), and a package of its own can add a command.
"""

from __future__ import annotations

import argparse
import sys
from importlib.metadata import EntryPoint, entry_points

GROUP = "compass.commands"
# one-line help, in the order of ``compass --help``; a registered command not listed here
# follows in name order
HELP = {
    "run": "run the compass daemon on the ports of a configuration",
    "sim": "simulated hardware on virtual serial ports, or to a recording",
    "demo": "simulator + daemon + listener in one go (what `make run` does)",
    "listen": "subscribe to the daemon over zenoh and print",
    "replay": "run a recording through the pipeline, faster than real time",
    "ttff": "the paper's time-to-first-fix experiment",
    "bench": "speed benchmarks of the hot kernels",
}


def commands() -> dict[str, EntryPoint]:
    found = {ep.name: ep for ep in entry_points(group=GROUP)}
    names = [n for n in HELP if n in found] + sorted(set(found) - set(HELP))
    return {n: found[n] for n in names}


def _top_parser(cmds: dict[str, EntryPoint]) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="compass",
        description="Multi-sensor GNSS compass (dual-antenna carrier phase + MEMS + magnetometer).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="commands:\n" + "\n".join(f"  {k:<8} {HELP.get(k, '')}" for k in cmds)
        + "\n\n`compass COMMAND --help` for the options of one command.",
    )
    p.add_argument("command", nargs="?", choices=list(cmds), metavar="COMMAND")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmds = commands()
    if not cmds:
        print("compass: no commands registered (is the package installed? `pip install -e .`)",
              file=sys.stderr)
        return 2
    if not argv or argv[0] not in cmds:
        top = _top_parser(cmds)
        if not argv or argv[0] in ("-h", "--help"):
            top.print_help()
            return 0
        top.parse_args(argv[:1])   # prints the usage error and exits 2
        return 2
    name, rest = argv[0], argv[1:]
    module = cmds[name].load()
    parser = argparse.ArgumentParser(prog=f"compass {name}", description=HELP.get(name))
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    return int(module.main(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
