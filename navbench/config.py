"""Scenario and matrix files (TOML): loading, validation, defaults, content hash.

Validation is strict and happens before anything is computed or written: an unknown key, a wrong type, a value out
of range or an inconsistent time window raises :class:`~navbench.errors.ConfigError` whose one-line message names the
key (dotted path), the value, and what is allowed. Component tables (``[sensors.<id>]``, ``[truth.mission]``) are
checked against the keyword parameters of the component's factory, so a plugin's parameters are validated the same
way without the core knowing them.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import inspect
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from navbench.errors import ConfigError


@dataclass(frozen=True)
class Field:
    """One scalar/list setting: its type, default, and allowed range."""

    kind: type | tuple[type, ...]
    default: Any
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    choices: tuple[Any, ...] | None = None
    doc: str = ""


def _type_name(kind) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {float: "number", int: "integer", str: "string", bool: "boolean", list: "list", dict: "table"}
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def check_value(path: str, value: Any, field: Field) -> Any:
    """Type- and range-check one value; ints are accepted where floats are expected (and converted)."""
    kinds = field.kind if isinstance(field.kind, tuple) else (field.kind,)
    if isinstance(value, bool) and bool not in kinds:
        raise ConfigError(f"{path} = {value!r}: expected a {_type_name(field.kind)}, got a boolean")
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kinds):
        raise ConfigError(f"{path} = {value!r}: expected a {_type_name(field.kind)}, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{path} = {value!r}: must be a finite number")
    if field.choices is not None and value not in field.choices:
        raise ConfigError(f"{path} = {value!r}: allowed values are {', '.join(map(repr, field.choices))}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if field.minimum is not None:
            if field.exclusive_minimum and not value > field.minimum:
                raise ConfigError(f"{path} = {value!r}: must be > {field.minimum}")
            if not field.exclusive_minimum and not value >= field.minimum:
                raise ConfigError(f"{path} = {value!r}: must be >= {field.minimum}")
        if field.maximum is not None and not value <= field.maximum:
            raise ConfigError(f"{path} = {value!r}: must be <= {field.maximum}")
    return value


def did_you_mean(name: str, allowed: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest allowed name (a likely misspelling), else ``""``."""
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _reject_unknown(path: str, table: Mapping[str, Any], allowed: Iterable[str]) -> None:
    """ConfigError for the first key of ``table`` not in ``allowed``: names the key, its value and the allowed keys."""
    allowed = sorted(allowed)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        key = unknown[0]
        value = repr(table[key])
        value = value if len(value) <= 60 else value[:57] + "..."  # a stray sub-table can be long: one line
        raise ConfigError(f"unknown key {path}.{key} = {value}; allowed keys in [{path}]: "
                          f"{', '.join(allowed) or 'none'}{did_you_mean(key, allowed)}")


def check_table(path: str, table: Any, schema: Mapping[str, Field]) -> dict[str, Any]:
    """Validate a table against a schema; returns a new dict with defaults filled in."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path} = {table!r}: expected a table")
    _reject_unknown(path, table, schema)
    out = {}
    for key, field in schema.items():
        out[key] = check_value(f"{path}.{key}", table[key], field) if key in table else copy.deepcopy(field.default)
    return out


def check_factory_table(path: str, table: Any, factory: Callable[..., Any],
                        reserved: tuple[str, ...] = ()) -> dict[str, Any]:
    """Validate a component table against its factory's keyword parameters (names and the defaults' types).

    The component itself checks ranges when it is built; this catches misspelt keys and wrong types up front.
    ``reserved``: parameters the core passes itself, not allowed in the table (nor listed as allowed).
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path} = {table!r}: expected a table")
    params = {
        name: p for name, p in inspect.signature(factory).parameters.items()
        if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and name != "self" and name not in reserved
    }
    _reject_unknown(path, table, params)
    out = {}
    for key, value in table.items():
        default = params[key].default
        if default is not inspect.Parameter.empty and default is not None:
            if isinstance(default, bool) or isinstance(value, bool):
                if type(value) is not type(default):
                    raise ConfigError(f"{path}.{key} = {value!r}: expected a {_type_name(type(default))}")
            elif isinstance(default, (int, float)):
                if not isinstance(value, (int, float)):
                    raise ConfigError(f"{path}.{key} = {value!r}: expected a number")
                value = float(value) if isinstance(default, float) else value
            elif isinstance(default, (list, tuple)) and not isinstance(value, list):
                raise ConfigError(f"{path}.{key} = {value!r}: expected a list")
            elif isinstance(default, str) and not isinstance(value, str):
                raise ConfigError(f"{path}.{key} = {value!r}: expected a string")
        out[key] = value
    return out


def check_windows(path: str, windows: Any, start: float, end: float) -> list[list[float]]:
    """A list of ``[t0, t1]`` windows (s) inside ``[start, end]``, each with t0 < t1, sorted and not overlapping."""
    if not isinstance(windows, list):
        raise ConfigError(f"{path} = {windows!r}: expected a list of [start_s, end_s] pairs")
    out = []
    for i, window in enumerate(windows):
        if (not isinstance(window, list) or len(window) != 2
                or not all(isinstance(t, (int, float)) and not isinstance(t, bool) for t in window)):
            raise ConfigError(f"{path}[{i}] = {window!r}: expected a [start_s, end_s] pair of numbers")
        t0, t1 = float(window[0]), float(window[1])
        if not (start <= t0 < t1 <= end):
            raise ConfigError(f"{path}[{i}] = {window!r}: need {start} <= start_s < end_s <= {end}")
        if out and t0 < out[-1][1]:
            raise ConfigError(f"{path}[{i}] = {window!r}: windows must be sorted and must not overlap")
        out.append([t0, t1])
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning I/O and syntax errors into one-line ConfigErrors."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None


def content_hash(data: Any) -> str:
    """A stable hash of a resolved configuration (canonical JSON, sorted keys), 16 hex digits."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def check_array(key: str, value, shape: tuple[int, ...] | None, allowed: str):
    """``value`` as a finite float ``numpy`` array (of ``shape`` unless None), or a ConfigError naming ``key``."""
    import numpy as np  # lazily: the CLI imports this module and must start fast

    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} = {value!r}: expected {allowed}") from None
    if (shape is not None and arr.shape != shape) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{key} = {value!r}: expected {allowed}")
    return arr
