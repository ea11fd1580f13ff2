"""The payload tables of docs/protocol.md as a checker: the document is the one source of the
published fields, and this module reads it (nothing here restates a field).

A table is a Markdown table with the header ``| Name | Always? | Type | Unit | Description |``
under a heading whose first code span is the table's path: ``attitude``, ``fix``, ``status``
(the payloads), ``fix.windows`` (the object in field ``windows``), ``fix.integrity[]`` (the
items of the array in ``integrity``), ``status.ports.*`` (the values of the map in ``ports``).
A row named ``*`` admits further fields of its type. Types: ``string``, ``integer``, ``number``,
``boolean``, ``object``, ``array of T``, ``map of T``, ``T or U``, parentheses to group.

:func:`check(kind, payload)` returns the payload's deviations from its tables (empty: it
matches): a field the table does not list, a required field missing, a value of another type,
an object or array whose items break their own table.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

PROTOCOL_MD = Path(__file__).resolve().parent.parent / "docs" / "protocol.md"
HEADER = ["Name", "Always?", "Type", "Unit", "Description"]
KINDS = ("attitude", "fix", "status")


@dataclass(frozen=True)
class Field:
    name: str
    required: bool
    type: tuple           # parsed type: ("string",), ("array", T), ("map", T), ("or", T1, T2 ...)
    unit: str


def parse_type(text: str) -> tuple:
    """``array of (number or null)`` -> ("array", ("or", ("number",), ("null",)))."""
    tokens = re.findall(r"\(|\)|[a-z]+", text)
    pos = 0

    def alternatives():
        nonlocal pos
        alts = [single()]
        while pos < len(tokens) and tokens[pos] == "or":
            pos += 1
            alts.append(single())
        return alts[0] if len(alts) == 1 else ("or", *alts)

    def single():
        nonlocal pos
        tok = tokens[pos]
        pos += 1
        if tok == "(":
            t = alternatives()
            assert tokens[pos] == ")", text
            pos += 1
            return t
        if tok in ("array", "map"):
            assert tokens[pos] == "of", text
            pos += 1
            return (tok, single())
        if tok not in ("string", "integer", "number", "boolean", "object", "null"):
            raise ValueError(f"unknown type {tok!r} in {text!r}")
        return (tok,)

    t = alternatives()
    if pos != len(tokens):
        raise ValueError(f"type not understood: {text!r}")
    return t


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def load_tables(path: Path = PROTOCOL_MD) -> dict[str, dict[str, Field]]:
    """Path -> {field name -> Field} of every payload table in the document."""
    tables: dict[str, dict[str, Field]] = {}
    heading = None
    lines = path.read_text().splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("#"):
            m = re.search(r"`([^`]+)`", line)
            heading = m.group(1) if m else None
        elif line.startswith("|") and _cells(line) == HEADER:
            if heading is None or heading.split(".")[0] not in KINDS:
                raise ValueError(f"{path}:{i + 1}: a payload table without a path heading")
            if heading in tables:
                raise ValueError(f"{path}:{i + 1}: a second table for {heading}")
            rows: dict[str, Field] = {}
            i += 2                                          # header and |---| lines
            while i < len(lines) and lines[i].startswith("|"):
                name, always, typ, unit, _ = _cells(lines[i])
                name = name.strip("`")
                if always not in ("yes", "no"):
                    raise ValueError(f"{path}:{i + 1}: Always? must be yes or no, got {always!r}")
                if name in rows:
                    raise ValueError(f"{path}:{i + 1}: {heading}.{name} listed twice")
                rows[name] = Field(name, always == "yes", parse_type(typ), unit)
                i += 1
            tables[heading] = rows
            continue
        i += 1
    return tables


def _type_name(t: tuple) -> str:
    if t[0] == "or":
        return " or ".join(_type_name(a) for a in t[1:])
    if t[0] in ("array", "map"):
        return f"{t[0]} of ({_type_name(t[1])})"
    return t[0]


class Checker:
    def __init__(self, tables: dict[str, dict[str, Field]] | None = None):
        self.tables = load_tables() if tables is None else tables

    def check(self, kind: str, payload) -> list[str]:
        errors: list[str] = []
        self._object(kind, payload, kind, errors)
        return errors

    def _object(self, path: str, value, where: str, errors: list[str]) -> None:
        table = self.tables.get(path)
        if table is None:
            errors.append(f"{where}: no table {path} in docs/protocol.md")
            return
        if not isinstance(value, dict):
            errors.append(f"{where}: expected an object, got {value!r}")
            return
        for name, f in table.items():
            if f.required and name != "*" and name not in value:
                errors.append(f"{where}.{name}: missing")
        for name, v in value.items():
            f = table.get(name, table.get("*"))
            if f is None:
                errors.append(f"{where}.{name}: not documented")
            elif not self._value(f.type, f"{path}.{name}", v, f"{where}.{name}", errors):
                errors.append(f"{where}.{name}: {v!r} is not {_type_name(f.type)}")

    def _value(self, t: tuple, path: str, v, where: str, errors: list[str]) -> bool:
        """Whether ``v`` is of type ``t``; nested objects' own deviations go to ``errors``."""
        kind = t[0]
        if kind == "or":
            # the first alternative the value's JSON kind fits decides (no backtracking into
            # objects: a value is null, a scalar, an array or an object)
            for alt in t[1:]:
                if self._kind_fits(alt, v):
                    return self._value(alt, path, v, where, errors)
            return False
        if not self._kind_fits(t, v):
            return False
        if kind == "object":
            self._object(path, v, where, errors)
        elif kind == "array":
            for k, item in enumerate(v):
                if not self._value(t[1], path + "[]", item, f"{where}[{k}]", errors):
                    errors.append(f"{where}[{k}]: {item!r} is not {_type_name(t[1])}")
        elif kind == "map":
            for k, item in v.items():
                if not self._value(t[1], path + ".*", item, f"{where}.{k}", errors):
                    errors.append(f"{where}.{k}: {item!r} is not {_type_name(t[1])}")
        return True

    @staticmethod
    def _kind_fits(t: tuple, v) -> bool:
        kind = t[0]
        if kind == "null":
            return v is None
        if kind == "string":
            return isinstance(v, str)
        if kind == "boolean":
            return isinstance(v, bool)
        if kind == "integer":
            return isinstance(v, int) and not isinstance(v, bool)
        if kind == "number":
            return isinstance(v, (int, float)) and not isinstance(v, bool)
        if kind in ("object", "map"):
            return isinstance(v, dict)
        if kind == "array":
            return isinstance(v, list)
        return False


_CHECKER: Checker | None = None


def check(kind: str, payload) -> list[str]:
    """Deviations of one published payload from docs/protocol.md (empty: it matches)."""
    global _CHECKER
    if _CHECKER is None:
        _CHECKER = Checker()
    return _CHECKER.check(kind, payload)


def assert_documented(kind: str, payloads) -> int:
    """Every payload of ``kind`` matches docs/protocol.md and has its schema name; a yaw in
    [0, 360). Raises AssertionError with the first few deviations; returns the number checked."""
    bad = []
    n = 0
    for p in payloads:
        n += 1
        errs = check(kind, p)
        if isinstance(p, dict) and p.get("schema") != f"compass.{kind}":
            errs.append(f"{kind}.schema: {p.get('schema')!r}")
        if isinstance(p, dict):
            for where, yaw in ((f"{kind}.yaw_deg", p.get("yaw_deg")),
                               (f"{kind}.windows.yaw0_deg", (p.get("windows") or {}).get("yaw0_deg"))):
                if isinstance(yaw, (int, float)) and not 0.0 <= yaw < 360.0:
                    errs.append(f"{where}: {yaw} outside [0, 360)")
        if errs:
            bad.append(errs)
    assert not bad, f"{len(bad)} of {n} {kind} payloads deviate from docs/protocol.md, e.g. {bad[:3]}"
    return n
