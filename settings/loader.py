"""Loading the settings: defaults, a TOML file, `APP_*` environment, `--set`, CLI options.

Each source becomes a nested dict; they are merged in order (later wins) and validated once.
Every failure is a `SettingsError` with one line naming the field (dotted) or the file, the
bad value and what is allowed, with the source that supplied the value.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from settings.model import Settings

ENV_PREFIX = "APP_"
ENV_NESTING = "__"

# Explicit command-line options and the settings they set (any other key is a dotted path).
CLI_OPTIONS = {
    "team": "team",
    "seed": "seed",
    "backend": "backend",
    "gui": "sim.gui",
    "duration": "match.duration_s",
    "strategy": "strategy.name",
    "opponent": "opponent.strategy",
    "opponent_config": "opponent.config",
    "opponent_overrides": "opponent.overrides",
    "profile": "realism.profile",
    "fault": "faults",
}

_RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


class SettingsError(ValueError):
    """Settings could not be loaded; `str()` is one line naming the field or file.

    `problems` holds every problem found (the message reports the first and counts the rest).
    """

    def __init__(self, problems: Sequence[str]):
        self.problems = [_one_line(p) for p in problems] or ["settings: invalid"]
        more = len(self.problems) - 1
        tail = f" (and {more} more error{'s' if more > 1 else ''})" if more else ""
        super().__init__(self.problems[0] + tail)


# --- public API -----------------------------------------------------------------------------


def load_settings(
    config: Path | str | None = None,
    overrides: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    cli: Mapping[str, Any] | None = None,
) -> Settings:
    """The effective settings from all sources, later wins.

    config: a TOML file; overrides: `dotted.key=value` strings (`--set`); env: the environment
    (`os.environ` when None; `APP_MATCH__DURATION_S=120` sets match.duration_s); cli: explicit
    options, keyed by `CLI_OPTIONS` names or dotted paths, None values ignored.
    Raises SettingsError.
    """
    merged: dict[str, Any] = {}
    origin: dict[tuple[str, ...], str] = {}
    if config is not None:
        _apply(merged, origin, _read_toml(Path(config)), f"config file '{config}'")
    for name, value in sorted((os.environ if env is None else env).items()):
        if name.upper().startswith(ENV_PREFIX) and len(name) > len(ENV_PREFIX):
            path = _env_path(name)
            _apply(merged, origin, _nest(path, parse_value(value)), name)
    for item in overrides:
        path, value = _parse_override(item)
        _apply(merged, origin, _nest(path, value), f"--set {item}")
    for key, value in (cli or {}).items():
        if value is None:
            continue
        dotted = CLI_OPTIONS.get(key, key)
        flag = f"--{key.replace('_', '-')}" if key in CLI_OPTIONS else f"option {key}"
        _apply(merged, origin, _nest(_split_dotted(dotted, flag), value), flag)
    try:
        return Settings.model_validate(merged)
    except ValidationError as exc:
        raise SettingsError([_describe(e, merged, origin) for e in exc.errors()]) from None


def parse_value(text: str) -> Any:
    """A TOML value when `text` parses as one (`3`, `true`, `[0.5, -0.2]`), else the string."""
    try:
        parsed = tomllib.loads(f"v = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return parsed["v"] if list(parsed) == ["v"] else text


def to_toml(settings: Settings) -> str:
    """The settings as a TOML document, each field commented with its description."""
    data = settings.model_dump(mode="json")
    lines: list[str] = []
    _toml_table(lines, (), data, type(settings))
    return "\n".join(lines).strip() + "\n"


def to_json(settings: Settings) -> str:
    """The settings as indented JSON."""
    return settings.model_dump_json(indent=2) + "\n"


def json_schema() -> dict[str, Any]:
    """The JSON schema of `Settings` (descriptions carry units, bounds the ranges)."""
    return Settings.model_json_schema()


# --- sources --------------------------------------------------------------------------------


def _read_toml(path: Path) -> dict[str, Any]:
    label = f"config file '{path}'"
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SettingsError([f"{label}: not found"]) from None
    except IsADirectoryError:
        raise SettingsError([f"{label}: is a folder, not a file"]) from None
    except PermissionError:
        raise SettingsError([f"{label}: permission denied"]) from None
    except UnicodeDecodeError as exc:
        raise SettingsError([f"{label}: not UTF-8 text (byte {exc.start})"]) from None
    except OSError as exc:
        raise SettingsError([f"{label}: {exc.strerror or exc}"]) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        where = re.search(r"\s*\(at line (\d+), column (\d+)\)$", msg)
        if where:
            msg = msg[: where.start()]
            raise SettingsError(
                [f"{label}: invalid TOML at line {where[1]}, column {where[2]}: {msg}"]
            ) from None
        raise SettingsError([f"{label}: invalid TOML: {msg}"]) from None


def _env_path(name: str) -> tuple[str, ...]:
    parts = name[len(ENV_PREFIX):].lower().split(ENV_NESTING)
    if not all(parts):
        raise SettingsError(
            [f"settings: environment variable {name}: empty key part "
             f"(nest with '{ENV_NESTING}', e.g. {ENV_PREFIX}MATCH{ENV_NESTING}DURATION_S)"]
        )
    return tuple(parts)


def _parse_override(item: str) -> tuple[tuple[str, ...], Any]:
    key, sep, value = item.partition("=")
    if not sep:
        raise SettingsError([f"settings: --set {item!r}: expected dotted.key=value"])
    return _split_dotted(key.strip(), f"--set {item!r}"), parse_value(value.strip())


def _split_dotted(key: str, label: str) -> tuple[str, ...]:
    parts = tuple(key.split("."))
    if not all(parts):
        raise SettingsError(
            [f"settings: {label}: bad key {key!r} (expected e.g. match.duration_s)"]
        )
    return parts


def _nest(path: tuple[str, ...], value: Any) -> dict[str, Any]:
    for part in reversed(path[1:]):
        value = {part: value}
    return {path[0]: value}


def _apply(
    into: dict[str, Any],
    origin: dict[tuple[str, ...], str],
    layer: Mapping[str, Any],
    label: str,
    prefix: tuple[str, ...] = (),
) -> None:
    """Deep-merge `layer` into `into`, recording `label` as the origin of each leaf."""
    for key, value in layer.items():
        path = prefix + (key,)
        if isinstance(value, Mapping) and value and isinstance(into.get(key), dict):
            _apply(into[key], origin, value, label, path)
            continue
        into[key] = dict(value) if isinstance(value, Mapping) else value
        for old in [p for p in origin if p[: len(path)] == path]:
            del origin[old]
        for leaf in _leaves(value, path):
            origin[leaf] = label


def _leaves(value: Any, path: tuple[str, ...]) -> list[tuple[str, ...]]:
    if isinstance(value, Mapping) and value:
        return [leaf for k, v in value.items() for leaf in _leaves(v, path + (k,))]
    return [path]


# --- error messages -------------------------------------------------------------------------


def _describe(error: Mapping[str, Any], data: Mapping[str, Any], origin: Mapping) -> str:
    """One line for one pydantic error: field, value, what is allowed, where it came from."""
    loc = tuple(str(p) for p in error["loc"])
    kind = error["type"]
    field_path, field, item = _schema_walk(loc)
    name = ".".join(field_path) or "settings"
    source = _origin(field_path, origin)
    if kind == "extra_forbidden":
        parent = _schema_walk(loc[:-1])[1] if len(loc) > 1 else _root()
        allowed = list(_props(parent))
        guess = difflib.get_close_matches(loc[-1], allowed, n=1)
        hint = f", did you mean '{guess[0]}'?" if guess else ""
        return (f"settings: unknown key '{'.'.join(loc)}'{hint} "
                f"(allowed: {', '.join(allowed)}){_from(_origin(loc, origin))}")
    value = _lookup(data, field_path)
    if kind == "value_error" and field_path == ("faults",):  # the parser's own message
        msg = str(error.get("msg", "")).removeprefix("Value error, ")
        return f"settings: faults: {msg}{_from(source)}"
    if kind == "value_error" and "properties" in _resolve(field):
        msg = str(error.get("msg", "")).removeprefix("Value error, ")
        where = f"{name}: " if field_path else ""  # a whole-model check names its fields
        return f"settings: {where}{msg}{_from(source)}"
    if kind == "value_error":  # a field's own check: its message says what is allowed
        msg = str(error.get("msg", "")).removeprefix("Value error, ")
        return f"settings: {name} = {_show(value)}: {msg}{_from(source)}"
    allowed = _allowed(field, item, with_type=kind not in _RANGE_ERRORS)
    if not allowed:
        allowed = str(error.get("msg", "invalid")).lower()
    return f"settings: {name} = {_show(value)}: {allowed}{_from(source)}"


@functools.lru_cache(maxsize=1)
def _root() -> dict[str, Any]:
    return json_schema()  # cached: read, never modified


def _schema_walk(loc: tuple[str, ...]) -> tuple[tuple[str, ...], dict, dict | None]:
    """The deepest settings field on `loc`: its path, schema, and the item schema inside it."""
    root = _root()
    defs = root.get("$defs", {})
    node, path, field, item = root, (), root, None
    for part in loc:
        node = _resolve(node, defs)
        props = node.get("properties", {})
        if part in props:
            node = props[part]
            path, field, item = path + (part,), node, None
        elif part.isdigit() and "prefixItems" in node:
            items = node["prefixItems"]
            node = item = items[int(part)] if int(part) < len(items) else {}
        else:
            break
    return path, _resolve(field, defs) | _own(field), item


def _resolve(node: dict, defs: Mapping | None = None) -> dict:
    if "$ref" in node:
        defs = defs if defs is not None else _root().get("$defs", {})
        return defs[node["$ref"].rsplit("/", 1)[-1]]
    return node


def _own(node: dict) -> dict:
    return {k: v for k, v in node.items() if k != "$ref"}


def _props(node: dict) -> dict:
    return _resolve(node).get("properties", {})


def _allowed(field: dict, item: dict | None, with_type: bool) -> str:
    """What a field accepts, as the tail of 'must be ...' (from the schema)."""
    unit = _unit(field.get("description", ""))
    options = [o for o in field.get("anyOf", []) if o.get("type") != "null"]
    if len(options) == 1:  # an optional field (unset allowed): what its value must be
        return _allowed({**options[0], "description": field.get("description", "")}, item,
                        with_type)
    if "enum" in field or "const" in field:
        options = field.get("enum", [field.get("const")])
        return "allowed " + ", ".join(_show(o) for o in options)
    kind = field.get("type")
    if kind in ("number", "integer"):
        what = ("a number " if kind == "number" else "an integer ") if with_type else ""
        return f"must be {what}{_bounds(field)}{unit}".replace("  ", " ").rstrip()
    if kind == "boolean":
        return "must be true or false"
    if kind == "string":
        return "must be a string"
    if kind == "array" and "prefixItems" in field:
        items = field["prefixItems"]
        kinds = {i.get("type") for i in items}
        noun = "numbers" if kinds <= {"number", "integer"} else "values"
        bounds = {_bounds(i) for i in items}
        each = f", each {bounds.pop()}" if len(bounds) == 1 and "" not in bounds else ""
        return f"must be a list of {len(items)} {noun}{each} {unit}".replace("  ", " ").rstrip()
    if kind == "object" or "properties" in field:
        keys = list(field.get("properties", {}))
        return "must be a table" + (f" (keys: {', '.join(keys)})" if keys else "")
    return ""


def _bounds(node: dict) -> str:
    parts = []
    for key, op in (("exclusiveMinimum", ">"), ("minimum", ">="),
                    ("exclusiveMaximum", "<"), ("maximum", "<=")):
        if key in node:
            parts.append(f"{op} {_show(node[key])}")
    return (" and ".join(parts) + " ") if parts else ""


def _unit(description: str) -> str:
    match = re.match(r"\s*(\[[^\]]*\])", description)
    return match[1] if match else ""


def _origin(path: tuple[str, ...], origin: Mapping[tuple[str, ...], str]) -> str | None:
    for n in range(len(path), 0, -1):
        if path[:n] in origin:
            return origin[path[:n]]
    below = sorted({label for p, label in origin.items() if p[: len(path)] == path})
    return ", ".join(below) if path and below else None


def _from(source: str | None) -> str:
    return f" (from {source})" if source else ""


def _lookup(data: Any, path: tuple[str, ...]) -> Any:
    for part in path:
        if not isinstance(data, Mapping) or part not in data:
            return None
        data = data[part]
    return data


def _show(value: Any) -> str:
    """A value as TOML-ish text: 'red', true, 3.5, [0.5, -0.2], {a = 1}."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {_show(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# --- TOML output ----------------------------------------------------------------------------


def _toml_table(lines: list[str], path: tuple[str, ...], data: Mapping, model: Any) -> None:
    fields = getattr(model, "model_fields", {})
    tables = []
    for key, value in data.items():
        info = fields.get(key)
        sub = getattr(info, "annotation", None) if info else None
        if isinstance(value, Mapping) and hasattr(sub, "model_fields"):
            tables.append((key, value, sub))
            continue
        if isinstance(value, Mapping) and value:
            tables.append((key, value, None))
            continue
        if value is None:
            lines.append(f"# {_toml_key(key)} is unset")
            continue
        desc = getattr(info, "description", None) if info else None
        comment = f"  # {_one_line(desc)}" if desc else ""
        lines.append(f"{_toml_key(key)} = {_toml_value(value)}{comment}")
    for key, value, sub in tables:
        lines.append("")
        lines.append("[" + ".".join(_toml_key(k) for k in path + (key,)) + "]")
        _toml_table(lines, path + (key,), value, sub)


def _toml_key(key: str) -> str:
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", key) else json.dumps(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        items = ", ".join(
            f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items() if v is not None
        )
        return "{" + items + "}" if items else "{}"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
