"""Command profiles: piecewise insertion/rotation scripts for ``teleop_script`` (ROS-free).

A profile is a YAML file::

    rate: 20.0                # Hz at which rate commands are re-sent (keeps the node's watchdog fed)
    segments:
      - {duration: 5.0, insertion_rate: 0.004}                       # m/s, rad/s (rotation_rate)
      - {duration: 5.0, insertion_rate: 0.004, rotation_rate: 0.5}
      - {duration: 3.0, insertion: 0.05, rotation: 0.0}              # absolute targets (m, rad), then wait

Each segment is either a rate segment (``insertion_rate`` and/or ``rotation_rate``; a missing one is 0)
or a position segment (``insertion`` and/or ``rotation``), held for ``duration`` seconds.

Built-in profiles (``config/profiles/*.yaml``, e.g. ``advance_twist``, the README demo's) can be named instead
of a path; they are found wherever the package is installed (:mod:`catheter_sim_ros.resources`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from .resources import builtin_files

__all__ = ["Segment", "Profile", "DEMO_PROFILE", "builtin_profiles", "find_profile", "load_profile",
           "profile_from_dict"]

#: The README demo's profile (20 s advance and twist).
DEMO_PROFILE = "advance_twist"


@dataclass(frozen=True)
class Segment:
    duration: float                       # s
    insertion_rate: float | None = None   # m/s
    rotation_rate: float | None = None    # rad/s
    insertion: float | None = None        # m
    rotation: float | None = None         # rad

    @property
    def is_rate(self) -> bool:
        return self.insertion is None and self.rotation is None


@dataclass(frozen=True)
class Profile:
    segments: tuple[Segment, ...]
    rate: float = 20.0

    @property
    def duration(self) -> float:
        return sum(s.duration for s in self.segments)

    def at(self, t: float) -> tuple[int, Segment] | None:
        """The segment in force at ``t`` seconds after the start (None once the profile is over)."""
        end = 0.0
        for i, seg in enumerate(self.segments):
            end += seg.duration
            if t < end:
                return i, seg
        return None


def _num(raw: dict, key: str, where: str, positive: bool = False):
    v = raw.get(key)
    if v is None:
        return None
    if isinstance(v, str):
        try:
            v = float(v)
        except ValueError:
            pass
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}.{key}: must be a finite number (got {raw.get(key)!r})")
    if positive and v <= 0:
        raise ValueError(f"{where}.{key}: must be > 0 (got {v!r})")
    return float(v)


def profile_from_dict(data, source: str = "profile") -> Profile:
    if not isinstance(data, dict):
        raise ValueError(f"{source}: top level must be a mapping with 'segments'")
    unknown = set(data) - {"rate", "segments", "description"}
    if unknown:
        raise ValueError(f"{source}: unknown keys {sorted(unknown)}; allowed: rate, segments, description")
    rate = _num(data, "rate", source, positive=True) or 20.0
    raw_segments = data.get("segments")
    if not isinstance(raw_segments, list) or not raw_segments:
        raise ValueError(f"{source}.segments: must be a non-empty list of segments")
    segments = []
    allowed = {"duration", "insertion_rate", "rotation_rate", "insertion", "rotation"}
    for i, raw in enumerate(raw_segments):
        where = f"{source}.segments[{i}]"
        if not isinstance(raw, dict):
            raise ValueError(f"{where}: must be a mapping")
        bad = set(raw) - allowed
        if bad:
            raise ValueError(f"{where}: unknown keys {sorted(bad)}; allowed: {', '.join(sorted(allowed))}")
        duration = _num(raw, "duration", where, positive=True)
        if duration is None:
            raise ValueError(f"{where}.duration: required (s, > 0)")
        vals = {k: _num(raw, k, where) for k in ("insertion_rate", "rotation_rate", "insertion", "rotation")}
        rate_keys = vals["insertion_rate"] is not None or vals["rotation_rate"] is not None
        pos_keys = vals["insertion"] is not None or vals["rotation"] is not None
        if rate_keys and pos_keys:
            raise ValueError(f"{where}: give rates (insertion_rate, rotation_rate) or targets (insertion, "
                             f"rotation), not both")
        if rate_keys or not pos_keys:
            vals["insertion_rate"] = vals["insertion_rate"] or 0.0
            vals["rotation_rate"] = vals["rotation_rate"] or 0.0
        segments.append(Segment(duration=duration, **vals))
    return Profile(tuple(segments), rate)


def builtin_profiles() -> dict[str, Path]:
    """Built-in profile names -> files (``config/profiles`` wherever the package is installed)."""
    return builtin_files("profiles")


def find_profile(name_or_path) -> Path:
    """A profile file from a path, or from a built-in name such as ``advance_twist``."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    profiles = builtin_profiles()
    if str(name_or_path) not in profiles:
        raise ValueError(f"profile {str(name_or_path)!r}: no such file, and not a built-in profile "
                         f"(available: {', '.join(profiles) or 'none'})")
    return profiles[str(name_or_path)]


def load_profile(path) -> Profile:
    """Load a profile from a YAML path or a built-in name; errors name the file and the key."""
    p = find_profile(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"profile {str(p)!r}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"profile {str(p)!r}: malformed YAML: {exc}") from None
    return profile_from_dict(data, source=f"profile {str(p)!r}")
