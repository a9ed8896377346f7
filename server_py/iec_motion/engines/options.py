"""Options as one typed declaration: what a user can choose, and nothing else.

Each engine's options (and the GA's, ga.GaOptions) are a frozen dataclass whose fields are
declared with `option(...)`: the default (per GA preset where presets differ), the bounds
or the allowed values, the proto field that carries it and one line of meaning. From that
one declaration come the validation (`resolve`), the presets, the mapping to and from the
proto messages (service/convert.py) and the option tables in docs/ (`table`,
`python -m iec_motion.engines.option_docs` rewrites them; a test checks they are current).
Checks that tie several options together (elitism below the population, say) stay with
the engine, after the per-option ones here.
"""

from __future__ import annotations

import functools
import math
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

import numpy as np

from ..errors import InvalidArgument

T = TypeVar("T")

PRESET_NAMES = ("paper", "default")


@dataclass(frozen=True)
class Spec:
    """What one option is: its default (and per preset), range or choices, proto field."""

    default: Any
    doc: str
    presets: Mapping[str, Any]
    low: float | None = None
    high: float | None = None
    choices: tuple[Any, ...] | None = None
    proto: str = ""  # the field of the engine's proto message ("" = the option's name)

    def default_for(self, preset: str) -> Any:
        return self.presets.get(preset, self.default)


def option(
    default: Any,
    doc: str,
    *,
    low: float | None = None,
    high: float | None = None,
    choices: Sequence[Any] | None = None,
    proto: str = "",
    paper: Any = ...,
) -> Any:
    """A dataclass field declaring one option. `paper`: its value in the GA's "paper"
    preset, where that differs from the default."""
    presets = {} if paper is ... else {"paper": paper}
    spec = Spec(default, doc, presets, low, high, tuple(choices) if choices else None, proto)
    return field(default=default, metadata={"spec": spec})


def specs(cls: type) -> Mapping[str, tuple[Spec, Any]]:
    """name -> (Spec, type hint) of every declared option of `cls`, in order. Read-only
    and made once per class: a declaration never changes, and `get_type_hints` costs
    ~1 ms a call (evaluating every annotation's string), which CreateSession paid dozens
    of times per request on the server's event loop (fill_message asked once per
    field)."""
    return types.MappingProxyType(_specs(cls))


@functools.cache
def _specs(cls: type) -> dict[str, tuple[Spec, Any]]:
    module = sys.modules[cls.__module__]
    hints = typing.get_type_hints(cls, vars(module))
    return {
        f.name: (f.metadata["spec"], hints[f.name]) for f in fields(cls) if "spec" in f.metadata
    }


def proto_field(cls: type, name: str) -> str:
    spec, _ = specs(cls)[name]
    return spec.proto or name


def _args(hint: Any) -> tuple[Any, bool]:
    """(the type, whether None is allowed) of a hint like `float | None`."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0], len(args) < len(typing.get_args(hint))
    return hint, False


def _range(spec: Spec) -> str:
    if spec.low is None and spec.high is None:
        return ""
    low = "" if spec.low is None else f"{spec.low:g}"
    high = "" if spec.high is None else f"{spec.high:g}"
    return f"{low}..{high}"


def check_value(name: str, value: Any, spec: Spec, hint: Any) -> Any:
    """The value as plain JSON data of its type, or ValueError naming the option."""
    kind, optional = _args(hint)
    if value is None:
        if optional:
            return None
        raise InvalidArgument(f"{name} must be given, got None")
    bounds = _range(spec)
    bounds = f" within {bounds}" if bounds else ""
    if kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise InvalidArgument(f"{name} must be true or false, got {value!r}")
        value = bool(value)
    elif kind is int:
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise InvalidArgument(f"{name} must be an integer{bounds}, got {value!r}")
        value = int(value)
    elif kind is float:
        if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)
        ):
            raise InvalidArgument(f"{name} must be a number{bounds}, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise InvalidArgument(f"{name} must be a finite number, got {value}")
    elif kind is str:
        if not isinstance(value, str):
            raise InvalidArgument(f"{name} must be a string, got {value!r}")
    elif typing.get_origin(kind) is list:
        if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
            raise InvalidArgument(f"{name} must be a list of library ids, got {value!r}")
        if not all(isinstance(v, str) for v in value):
            raise InvalidArgument(f"{name} must be a list of library ids, got {list(value)!r}")
        value = list(value)
    if spec.choices is not None and value not in spec.choices:
        raise InvalidArgument(f"{name} must be one of {list(spec.choices)}, got {value!r}")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if (spec.low is not None and value < spec.low) or (
            spec.high is not None and value > spec.high
        ):
            raise InvalidArgument(f"{name} must be{bounds}, got {value}")
    return value


def resolve(
    cls: type[T],
    given: Mapping[str, Any] | None,
    *,
    label: str,
    preset: str = "default",
    adjust: Mapping[str, Any] | None = None,
) -> T:
    """`cls` from the preset's defaults, then `adjust` (an engine's own preset values),
    then what the user gave (None = the default); each value checked."""
    given = {k: v for k, v in dict(given or {}).items() if v is not None}
    declared = specs(cls)
    unknown = sorted(set(given) - set(declared))
    if unknown:
        raise InvalidArgument(f"unknown {label} options {unknown}; known: {sorted(declared)}")
    values = {name: spec.default_for(preset) for name, (spec, _) in declared.items()}
    values.update(adjust or {})
    values.update(given)
    out = {
        name: check_value(name, values[name], spec, hint) for name, (spec, hint) in declared.items()
    }
    return cls(**out)


# ------------------------------------------------------------------ documentation


def _shown(value: Any) -> str:
    if value is None:
        return "automatic"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'`"{value}"`'
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def table(cls: type, message: str) -> str:
    """The markdown table of `cls`'s options: proto field, defaults, range, meaning."""
    declared = specs(cls)
    has_presets = any(spec.presets for spec, _ in declared.values())
    head = "| option | proto `" + message + "` | "
    head += "`paper` | `default` |" if has_presets else "default |"
    rows = [head + " values | meaning |", "|---" * (6 if has_presets else 5) + "|"]
    for name, (spec, hint) in declared.items():
        kind, _ = _args(hint)
        if spec.choices is not None:
            values = ", ".join(_shown(c) for c in spec.choices)
        elif spec.low is not None or spec.high is not None:
            values = _range(spec)
        else:
            values = getattr(kind, "__name__", str(kind)).replace("list", "list of")
        defaults = [_shown(spec.default_for(p)) for p in PRESET_NAMES] if has_presets else []
        if not has_presets:
            defaults = [_shown(spec.default)]
        rows.append(
            f"| `{name}` | `{spec.proto or name}` | " + " | ".join(defaults) + f" | {values} "
            f"| {spec.doc} |"
        )
    return "\n".join(rows) + "\n"
