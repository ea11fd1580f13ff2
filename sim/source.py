"""The interface between simulated hardware and its runner (``compass sim``).

A source is an object with

* ``ports: dict[str, str | None]``: port name (the daemon's: ``imu``, ``gnss_a`` ...) -> path
  where the runner links that port's pty slave (None: only printed);
* ``truth_path: str | None`` and ``duration_s: float`` (0 = forever);
* ``events(t0_ns, duration_s=None) -> Iterator[SimEvent]``: the byte stream of every port and
  the truth rows, in nondecreasing time order; ``t_ns`` is host monotonic time, starting at
  ``t0_ns``; an event on port :data:`TRUTH` carries one JSON line for the truth file;
* ``on_input(port, data, t_ns=None) -> list[SimEvent]``: bytes the daemon wrote to a port
  (receiver configuration) at host time ``t_ns``; returns the device's replies, each at its own
  time, for the runner to send (without ``t_ns``, in-process use, a source may instead put
  them into its ``events()`` stream);
* optionally ``prepare()``: build what generating needs before the time origin is chosen (the
  live runner calls it, so the first bytes are not late), and ``unplugged() -> [(port,
  t_start_s, t_end_s)]``: intervals in which the live runner removes a port's pty.

A scenario file names its source with a top-level ``source = "..."`` (see ``sim.cli.SOURCES``);
the source module's ``from_scenario(data, file)`` validates the rest and returns the source. A
dataset file (``compass sim --dataset``) gives a ``sim.dataset_source.DatasetSource``.
"""

from __future__ import annotations

from typing import NamedTuple

TRUTH = "truth"


class SimEvent(NamedTuple):
    t_ns: int
    port: str
    data: bytes
