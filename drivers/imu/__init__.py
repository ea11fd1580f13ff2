"""IMU drivers: the bridge protocol (serial and CAN), the sensor chips, the sample decoder and the
bridge clock fit; and the table of chips.

:data:`CHIPS` maps a chip name (the ``chip`` key of ``[imu.gyro]``, ``[imu.acc]``, ``[imu.mag]``
in the daemon's configuration and in a simulator scenario) to the role it plays and the module
of its driver, in the manner of python-can's ``BACKENDS`` (modules are imported when first
asked for). :mod:`drivers.imu.chip` lists what a chip module provides; adding a chip is that
module and one row here (docs/sensors.md, "Adding an IMU chip"). An unknown chip, or a chip of
another role, is an error.

Modules: :mod:`drivers.imu.bridge` (serial frames), :mod:`drivers.imu.can_bridge` (CAN frames and
the CAN reader thread), :mod:`drivers.imu.adis16255`, :mod:`drivers.imu.sca3000`,
:mod:`drivers.imu.hmc5843` (the chips), :mod:`drivers.imu.decoder` (frames -> calibrated
records, and the encoder the simulator uses), :mod:`drivers.imu.clock` (device time -> host time).
"""

from __future__ import annotations

import importlib
from types import ModuleType

from core.params import Variant

ROLES = ("gyro", "acc", "mag")

CHIPS: dict[str, tuple[str, str]] = {
    # chip: (role, module)
    "adis16255": ("gyro", "drivers.imu.adis16255"),   # Analog Devices ADIS16255, one per axis
    "sca3000": ("acc", "drivers.imu.sca3000"),         # VTI / Murata SCA3000-D01, three axes
    "hmc5843": ("mag", "drivers.imu.hmc5843"),         # Honeywell HMC5843, three axes
}


def chips_of(role: str) -> tuple[str, ...]:
    """The chips that can play ``role``."""
    return tuple(name for name, (r, _) in CHIPS.items() if r == role)


def chip_driver(name: str, role: str | None = None) -> ModuleType:
    """The module of chip ``name`` (of ``role``, if given); ValueError naming the known chips."""
    entry = CHIPS.get(name) if isinstance(name, str) else None
    if entry is None or (role is not None and entry[0] != role):
        known = chips_of(role) if role is not None else tuple(CHIPS)
        raise ValueError(f"unknown {role + ' ' if role else ''}chip {name!r}; known: " + ", ".join(map(repr, known)))
    return importlib.import_module(entry[1])


def all_chip_drivers() -> list[ModuleType]:
    """Every chip's module, in table order (the bridge parsers' sensor-id tables)."""
    return [importlib.import_module(module) for _, module in CHIPS.values()]


def chip_variant(role: str) -> Variant:
    """How a ``[imu.<role>]`` table names its chip (``chip``) and where the chip's own keys go
    (its ``Options``; ``core.params.options_field``)."""
    return Variant("chip", lambda: chips_of(role), lambda name: chip_driver(name, role).Options)
