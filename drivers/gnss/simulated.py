"""What a simulated receiver (``SimulatedReceiver`` of a driver module) is given and returns.

The simulator (``sim/world.py``) computes the observables of both antennas (``sim/gnss.py``);
the receiver type decides what goes on the wire and when, and how the device answers the
commands the daemon writes to it. That part lives with the driver, in its
``SimulatedReceiver``, built as ``SimulatedReceiver(options, sky, ephemeris_at_start)`` with

* ``options``: the driver's ``SimulatedOptions`` (its own keys of the scenario's ``[gnss.x]``);
* ``sky``: a :class:`Sky`, the simulator's broadcast ephemerides (by satellite, every system
  flown) and GPS time;
* ``ephemeris_at_start``: whether the device behaves as if it had been tracking before the
  start (a receiver that sends its decoded ephemerides only as they are broadcast sends those
  of the frame before the start at once; ``[gnss] ephemeris_at_start`` of the scenario).

and used through three methods, called in time order:

* ``answer(data, now_s) -> list[bytes]``: the bytes the host wrote to the port (any cut) at
  scenario time ``now_s``; each returned item is sent as one reply shortly after;
* ``epoch_messages(epoch: SimulatedEpoch) -> list[bytes]``: the messages of one measurement
  epoch, all sent from ``epoch.t_ready_s`` on, in this order;
* ``navigation_messages(t0_s, t1_s) -> list[tuple[float, bytes]]``: the navigation messages
  (ephemerides) due in the block ``[t0_s, t1_s)``, after that block's epochs were given, each
  with the scenario time it is ready to be sent.

No simulator module is imported here or by a driver (drivers import only core and drivers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from core.frames import GnssEpoch, KeplerEphemeris, ReceiverPosition


class Sky(Protocol):
    """The simulator's sky as a simulated receiver sees it."""

    def gps_time(self, t_s: float) -> tuple[int, float]:
        """GPS week and time of week at scenario time ``t_s``."""
        ...

    def ephemeris(self, sv: str, week: int, tow_s: float) -> KeplerEphemeris | None:
        """The ephemeris satellite ``sv`` ("G05", "E11") broadcasts at that time, on its message's
        LSB grid (None: not in the sky)."""
        ...


@dataclass(frozen=True)
class SimulatedEpoch:
    """One measurement epoch of one receiver, as the simulator computed it."""

    t_s: float                                        # scenario time of the epoch (receiver a's sampling instant)
    t_tag_s: float                                    # scenario time of the epoch's time tag
    t_ready_s: float                                  # scenario time the receiver starts sending it
    epoch: GnssEpoch                                  # the observables of every system flown (t_rx_ns = 0)
    position: ReceiverPosition                        # the receiver's own position solution
    el_az_deg: dict[str, tuple[float, float]]         # tracked satellites ("G05"): elevation, azimuth
    sub_half_cycle: dict[str, bool]                   # per satellite: a half cycle was subtracted from the phase
