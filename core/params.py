"""Validation helpers for parameter dataclasses.

Tunable parts of the core expose a frozen dataclass of parameters with defaults. Its
``__post_init__`` calls :func:`check`, which raises :class:`ParamError` naming the field and
what was expected; the configuration loader turns that into a message naming the file and the
dotted key. The core itself never reads a file.

A table whose keys depend on one of them (a receiver ``type``, an IMU ``chip``) is a
dataclass with an :func:`options_field` described by a :class:`Variant`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable, Iterable


class ParamError(ValueError):
    """A parameter value outside what is allowed; ``key`` is the field name."""

    def __init__(self, key: str, expected: str):
        super().__init__(f"{key}: expected {expected}")
        self.key = key
        self.expected = expected


def check(condition: bool, key: str, expected: str) -> None:
    if not condition:
        raise ParamError(key, expected)


@dataclass(frozen=True)
class Variant:
    """A table whose meaning depends on one of its keys: ``selector`` (e.g. ``type``) names the
    variant, one of ``choices()``, and ``options_class(name)`` is the dataclass of that
    variant's own keys, which sit in the same table (see :func:`options_field`)."""

    selector: str
    choices: Callable[[], Iterable[str]]
    options_class: Callable[[str], type]


def options_field(variant: Variant):
    """The dataclass field for the options of a :class:`Variant`: the configuration loader
    (``service.config.build``) fills it from the table's keys that are not the dataclass's
    own; it is None when the dataclass is made in code, and its ``__post_init__`` then fills in
    the defaults (``fill_options``)."""
    return field(default=None, metadata={"variant": variant})


def fill_options(obj, name: str = "options") -> None:
    """In ``__post_init__`` of a frozen dataclass with an :func:`options_field`: check the
    selector and, when the options are missing, set the variant's defaults."""
    variant: Variant = next(f for f in dataclasses.fields(obj) if f.name == name).metadata["variant"]
    choice = getattr(obj, variant.selector)
    choices = tuple(variant.choices())
    check(choice in choices, variant.selector, "one of " + ", ".join(map(repr, choices)))
    if getattr(obj, name) is None:
        object.__setattr__(obj, name, variant.options_class(choice)())
