"""Validation of configuration mappings (scenes, solver settings): every error names the key and the allowed
values, as ``ValueError("<key>: <problem>")``."""
from __future__ import annotations

import math

__all__ = ["fail", "mapping", "check_keys", "number", "choice", "yaml_float"]


def fail(key: str, message: str):
    """Raise ``ValueError("<key>: <message>")``."""
    raise ValueError(f"{key}: {message}")


def mapping(value, key: str) -> dict:
    """``value`` if it is a mapping, {} for None; anything else is an error naming ``key``."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        fail(key, f"must be a mapping (got {type(value).__name__})")
    return value


def check_keys(d: dict, allowed, key: str) -> None:
    """A key of ``d`` not in ``allowed`` is an error that lists the allowed ones."""
    unknown = sorted(set(d) - set(allowed))
    if unknown:
        fail(f"{key}.{unknown[0]}" if key else unknown[0],
             f"unknown key (allowed: {', '.join(sorted(allowed))})")


def number(d: dict, name: str, key: str, default=None, low=None, high=None, low_open=True,
           high_open=False, integer=False):
    """``d[name]`` as a finite float (or int with ``integer``) in the range given by ``low`` / ``high`` (open or
    closed ends); ``default`` when absent (None: required)."""
    full = f"{key}.{name}" if key else name
    v = d.get(name, default)
    if v is None:
        if default is None and name not in d:
            fail(full, "is required")
        return None
    v = yaml_float(v)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(full, f"must be a number (got {v!r})")
    if integer and int(v) != v:
        fail(full, f"must be an integer (got {v!r})")
    if not math.isfinite(v):
        fail(full, f"must be finite (got {v!r})")
    lo_txt = "(" if low_open else "["
    hi_txt = ")" if high_open else "]"
    rng = f"{lo_txt}{low if low is not None else '-inf'}, {high if high is not None else 'inf'}{hi_txt}"
    if low is not None and (v <= low if low_open else v < low):
        fail(full, f"must be in {rng} (got {v!r})")
    if high is not None and (v >= high if high_open else v > high):
        fail(full, f"must be in {rng} (got {v!r})")
    return int(v) if integer else float(v)


def choice(d: dict, name: str, key: str, allowed, default):
    """``d[name]`` (default ``default``), which must be one of ``allowed``."""
    value = d.get(name, default)
    if value not in allowed:
        fail(f"{key}.{name}", f"must be one of {', '.join(allowed)} (got {value!r})")
    return value


def flag(d: dict, name: str, key: str, default: bool) -> bool:
    """``d[name]`` as a bool (YAML true/false), ``default`` when absent."""
    v = d.get(name, default)
    if not isinstance(v, bool):
        fail(f"{key}.{name}", f"must be true or false (got {v!r})")
    return v


def yaml_float(v):
    """PyYAML follows YAML 1.1, which reads ``5.0e6`` (no exponent sign) as a string; accept it."""
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v
