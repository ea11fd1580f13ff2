"""GNSS receiver drivers, and the table of receiver types.

:data:`RECEIVERS` maps a receiver type (the ``type`` key of a ``[gnss.x]`` table, in the
daemon's configuration and in a simulator scenario) to the module of its driver, which holds
everything that type needs (in the manner of python-can's ``BACKENDS``; modules are imported
when a type is first asked for):

* ``Options``: frozen dataclass of the type's own keys in the daemon's ``[gnss.x]`` (the common
  ones, ``port``, ``baudrate`` ..., are ``service.config.GnssReceiverConfig``'s), validated in
  ``__post_init__``; ``Options().configure_options()`` is the type's part of the keyword
  options of ``configure``;
* ``parser(receiver_id)``: its incremental parser (``drivers.parser.FrameParser``);
* ``configure(reader, **options)``: the on-open hook that configures the receiver
  (``drivers.gnss.replies``; optional);
* ``SIGNAL_SYSTEMS`` (optional): the systems (RINEX letters) ``configure`` can enable; the
  pipeline then passes ``systems=``, those of ``[gnss_dd] systems`` among them (u-blox; a type
  without it, such as Ashtech, tracks what it tracks: GPS);
* ``SimulatedOptions`` and ``SimulatedReceiver``: its keys in a scenario's ``[gnss.x]`` and the
  simulated device (``drivers.gnss.simulated``).

Adding a receiver type is one module (or package) here and one row in :data:`RECEIVERS`
(docs/gnss-drivers.md, "Adding a receiver type"). An unknown type is an error, never a default.

Shared by the drivers: :mod:`drivers.gnss.replies` (the configuration thread and its reply
queue), :mod:`drivers.gnss.nmea_scan` (NMEA sentences inside binary streams),
:mod:`drivers.gnss.lnav` (GPS LNAV subframes), :mod:`drivers.gnss.simulated` (the simulated
receiver's interface). :mod:`drivers.gnss.rinex` reads RINEX files.
"""

from __future__ import annotations

import importlib
from types import ModuleType

RECEIVERS: dict[str, str] = {
    "ubx": "drivers.gnss.ubx",            # u-blox 8 / 9, UBX (RXM-RAWX, RXM-SFRBX, NAV-PVT)
    "ashtech": "drivers.gnss.ashtech",    # Ashtech / Magellan AC12, G12/DG14 ($PASHR,MCA/PBN/SNV)
}


def receiver_driver(receiver_type: str) -> ModuleType:
    """The driver module of ``receiver_type``; ValueError naming the known types if there is none."""
    try:
        name = RECEIVERS[receiver_type]
    except (KeyError, TypeError):
        raise ValueError(f"unknown receiver type {receiver_type!r}; known: "
                         + ", ".join(map(repr, RECEIVERS))) from None
    return importlib.import_module(name)
