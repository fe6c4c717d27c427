"""A decoder built from docs/protocol.md alone: its key table, header table, ZoneInfo and
EventInfo lines, mode line and message rows. It shares nothing with transport/ (no import of
the codec or the Structs), so a recorded run that it accepts is a run the doc describes, and
a field, type value, range or key the code sends and the doc lacks fails here (issue #13).

The doc's types are the ones its rows write: `int`, `int ≥ 0`, `int 0..255`, `float ≥ 0`,
`bool`, `str`, `[T]`, `[2]`, `[x, y]`, `N×2`, `N×3`, `{id: T}`, `{reason: T}`, `[a, b]` (a pair
of ints), `[(target: int, range: m, bearing: rad)]`, `"a" | "b"`, `ZoneInfo`, `EventInfo`;
units after a type are words and are ignored.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

DOC_PATH = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
ENTRY = re.compile(r"`([a-z_][a-z0-9_]*)(?:: ([^`]*))?`")
UNITS = re.compile(r"\s+(?:\(P11, P12, P22\)\s+)?(?:m/s|m²|m|rad|s)(?:\s*\(>0\))?\s*$")


class DocError(ValueError):
    """A payload the doc does not describe; the message says where and why."""


def _fail(path: str, why: str):
    raise DocError(f"{path}: {why}")


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


class DocSchema:
    def __init__(self, text: str | None = None):
        self.text = DOC_PATH.read_text() if text is None else text
        self.keys = self._keys()
        self.header = self._header()
        self.kinds = set(re.search(r"of the key \(`([a-z ]+)`\)", self.text).group(1).split())
        self.rows = self._rows()
        self.nested = {name: self._braced(name) for name in ("ZoneInfo", "EventInfo")}
        modes = re.search(r"`mode` \([^)]*\) is one of `([^`]*)`", self.text).group(1)
        self.types: dict[str, str] = {"mode": modes}
        for fields in [*self.nested.values(), *self.rows.values()]:
            for name, typ in fields.items():
                if typ is not None:
                    self.types.setdefault(name, typ)
        self.reasons = set(re.findall(r"^\| `([a-z_]+)`(?: / `[a-z_]+`)? \|", self.text, re.M)
                           + re.findall(r"^\| `[a-z_]+` / `([a-z_]+)` \|", self.text, re.M))

    # -- reading the doc ---------------------------------------------------------------
    def _keys(self) -> list[tuple[re.Pattern, str]]:
        out = []
        for pattern, message in re.findall(r"^\| `rtt/<run>/([^`]+)` \| ([A-Za-z]+)", self.text,
                                           re.M):
            rx = re.escape(pattern).replace(re.escape("<robot>"), r"(\d+)")
            rx = rx.replace(re.escape("<id>"), r"(\d+)")
            out.append((re.compile(rx + "$"), message))
        return out

    def _header(self) -> dict[str, str]:
        table = self.text.split("### Header (every message)")[1].split("###")[0]
        return {n: t for n, t in re.findall(r"^\| `([a-z]+)` \| ([^|]+) \|", table, re.M)}

    def _rows(self) -> dict[str, dict[str, str | None]]:
        out = {}
        for line in self.text.splitlines():
            m = re.match(r"\| `([A-Z][A-Za-z]+)` \| (.*) \|$", line)
            if m:
                out[m.group(1)] = self._entries(m.group(2))
        return out

    @staticmethod
    def _entries(row: str) -> dict[str, str | None]:
        row = row.replace(r"\|", "|")
        out: dict[str, str | None] = {}
        for name, typ in ENTRY.findall(row):
            if typ:
                out[name] = typ
            else:
                out.setdefault(name, None)
        return out

    def _braced(self, name: str) -> dict[str, str | None]:
        body = re.search(rf"^`{name}` `\{{(.*)\}}`", self.text, re.M).group(1)
        out: dict[str, str | None] = {}
        for part in _split_top(body, ","):
            field, _, typ = part.partition(":")
            out[field.strip()] = typ.strip() or None
        return out

    # -- decoding ------------------------------------------------------------------------
    def message_of(self, key: str) -> str:
        for rx, message in self.keys:
            if rx.match(key):
                return message
        _fail(key, "no key of the doc's key table")

    def decode(self, key: str, d: dict) -> str:
        """Check map `d` heard on `key` (the part after `rtt/<run>/`); return its message."""
        message = self.message_of(key)
        if not isinstance(d, dict):
            _fail(key, "not a map")
        if d.get("type") not in self.kinds:
            _fail(key, f"type {d.get('type')!r} not in the doc's kinds")
        fields = self.rows.get(message)
        if fields is None:
            _fail(key, f"{message} has no row")
        for name, value in d.items():
            path = f"{message}.{name}"
            if name == "type":
                continue
            if name in self.header:
                self.check(self.header[name].split(",")[0], value, path, self.header[name])
                continue
            if name not in fields:
                _fail(path, "field not in its row")
            typ = fields[name] or self.types.get(name)
            if typ is None:
                _fail(path, "documented nowhere with a type")
            self.check(typ, value, path)
        return message

    def check(self, typ: str, v, path: str, note: str = "") -> None:
        t = UNITS.sub("", typ.strip())
        if "|" in t:
            choices = [c.strip().strip('"') for c in t.split("|")]
            if v not in choices:
                _fail(path, f"{v!r} not one of {choices}")
        elif t in self.nested:
            if not isinstance(v, dict):
                _fail(path, "not a map")
            for name, value in v.items():
                if name not in self.nested[t]:
                    _fail(f"{path}.{name}", f"not a field of {t}")
                sub = self.nested[t][name] or self.types.get(name)
                self.check(sub, value, f"{path}.{name}")
        elif t.startswith("int"):
            if not isinstance(v, int) or isinstance(v, bool):
                _fail(path, f"{v!r} is not an int")
            _bounds(t[3:] + " " + note, v, path)
        elif t.startswith("float"):
            if not _number(v):
                _fail(path, f"{v!r} is not a finite number")
            _bounds(t[5:] + " " + note, v, path)
        elif t == "bool":
            if not isinstance(v, bool):
                _fail(path, f"{v!r} is not a bool")
        elif t == "str":
            if not isinstance(v, str):
                _fail(path, f"{v!r} is not a str")
        elif m := re.fullmatch(r"N×(\d)", t):
            self._rows_of(v, int(m.group(1)), path)
        elif t.startswith("{") and t.endswith("}"):
            kname, _, vtype = t[1:-1].partition(":")
            if not isinstance(v, dict):
                _fail(path, "not a map")
            for k, item in v.items():
                if kname.strip() == "id" and (not isinstance(k, int) or isinstance(k, bool)):
                    _fail(path, f"key {k!r} is not an id")
                if kname.strip() == "reason" and k not in self.reasons:
                    _fail(path, f"key {k!r} is not a documented reason")
                self.check(vtype, item, f"{path}[{k}]")
        elif t.startswith("[(") and t.endswith(")]"):
            parts = [p.partition(":")[2].strip() for p in _split_top(t[2:-2], ",")]
            if not isinstance(v, list):
                _fail(path, "not a list")
            for i, item in enumerate(v):
                if not isinstance(item, list) or len(item) != len(parts):
                    _fail(f"{path}[{i}]", f"not a {len(parts)}-tuple")
                for j, (p, x) in enumerate(zip(parts, item)):
                    self.check(p if p.startswith("int") else "float", x, f"{path}[{i}][{j}]")
        elif t.startswith("[") and t.endswith("]"):
            self._list(t[1:-1].strip(), v, path, positive="(>0)" in typ)
        else:
            _fail(path, f"the doc's type {typ!r} is not one this decoder reads")

    def _list(self, inner: str, v, path: str, positive: bool) -> None:
        if not isinstance(v, list):
            _fail(path, f"{v!r} is not a list")
        if inner.isdigit():  # [2]: a vector of that length
            self._vector(v, int(inner), path, positive)
        elif inner.startswith(("[", "(")) or "," not in inner:  # [[int]], [T]: a list of T
            for i, item in enumerate(v):
                self.check(inner, item, f"{path}[{i}]")
        else:  # [x, y] a point; [coordinator, term] a pair of ints
            names = [n.strip() for n in inner.split(",")]
            if names in (["x", "y"], ["σx²", "σy²"]):
                self._vector(v, 2, path, positive)
            else:
                if len(v) != len(names):
                    _fail(path, f"{v!r} is not [{inner}]")
                for i, x in enumerate(v):
                    self.check("int", x, f"{path}[{i}]")

    @staticmethod
    def _vector(v, n: int, path: str, positive: bool) -> None:
        if len(v) != n or not all(_number(x) for x in v):
            _fail(path, f"{v!r} is not {n} numbers")
        if positive and not all(x > 0 for x in v):
            _fail(path, f"{v!r} is not positive")

    def _rows_of(self, v, n: int, path: str) -> None:
        if not isinstance(v, list):
            _fail(path, "not a list")
        for i, row in enumerate(v):
            self._vector(row if isinstance(row, list) else [None], n, f"{path}[{i}]", False)


def _split_top(text: str, sep: str) -> list[str]:
    """`text` split on `sep` outside brackets and quotes."""
    out, depth, cur, quoted = [], 0, "", False
    for ch in text:
        if ch == '"':
            quoted = not quoted
        elif not quoted and ch in "[({":
            depth += 1
        elif not quoted and ch in "])}":
            depth -= 1
        if ch == sep and depth == 0 and not quoted:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if cur.strip():
        out.append(cur.strip())
    return out


def _bounds(text: str, v, path: str) -> None:
    """The constraints a type writes after itself: `≥ 0`, `≥ −1`, `0..255`, `0 ≤ t ≤ 1e12`."""
    text = text.replace("−", "-")
    lows = [float(x) for x in re.findall(r"≥\s*(-?[\d.e]+)", text)]
    lows += [float(x) for x in re.findall(r"(-?[\d.e]+)\s*≤", text)]
    highs = [float(x) for x in re.findall(r"≤\s*(-?[\d.e]+)", text)]
    if m := re.search(r"(-?\d+)\.\.(-?\d+)", text):
        lows.append(float(m.group(1)))
        highs.append(float(m.group(2)))
    if any(v < lo for lo in lows) or any(v > hi for hi in highs):
        _fail(path, f"{v!r} outside {text.strip()!r}")
