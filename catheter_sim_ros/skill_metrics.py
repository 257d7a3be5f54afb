"""Skill metrics of a navigation run, one definition for the training environment, the node and logs.

A :class:`SkillMeter` takes the run sample by sample (:meth:`SkillMeter.update`, or :meth:`SkillMeter.update_state`
with a :class:`~catheter_sim_ros.simulation.State`) and gives a :class:`SkillMetrics`. Each sample's values hold
over the interval that ends at it (the tick that produced them), so a run's integrals (mean force, time above
the threshold, fluoroscopy time) are sums over its ticks, whichever program replays them.

Forces: the *tip* force is the wall's force on the tip node (``State.tip_wrench[:3]``); the *wall* force is the
largest single contact force anywhere on the catheter (what the vessel wall feels at one point). Units: SI.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["SkillMeter", "SkillMetrics", "DEFAULT_FORCE_THRESHOLD", "DEFAULT_GOAL_RADIUS", "CONTACT_FORCE_FLOOR"]

#: Wall force (N) above which a run counts time at risk. Our choice: an order of magnitude above the carotid
#: scene's contact forces while steering (<= 0.06 N measured) and well below the 1-2 N that perforate.
DEFAULT_FORCE_THRESHOLD = 0.1
#: Distance (m) of the tip from the target that counts as reaching it: about one ICA lumen radius.
DEFAULT_GOAL_RADIUS = 0.004
#: A contact force below this (N) is no wall contact: the softplus law pushes with a few µN at the wall itself.
CONTACT_FORCE_FLOOR = 1e-4


@dataclass(frozen=True)
class SkillMetrics:
    """Scores of one run (SI units); ``time_to_target`` and ``path_ratio`` are NaN where they do not apply."""

    success: bool                     # the tip came within goal_radius of the target
    time_to_target: float             # s from the first sample to the first within goal_radius (NaN: never)
    duration: float                   # s covered by the samples
    tip_path_length: float            # m travelled by the tip
    path_ratio: float                 # tip path length / centreline path length to the target (NaN: unknown)
    max_tip_force: float              # N, largest wall force on the tip node
    mean_tip_force: float             # N, its time mean
    max_wall_force: float             # N, largest single contact force anywhere on the catheter
    mean_wall_force: float            # N, its time mean
    time_above_force_threshold: float  # s with the wall force above force_threshold
    wall_contacts: int                # number of times the catheter came into contact (onsets)
    fluoroscopy_time: float           # s with the fluoroscopy on
    force_threshold: float            # N, the threshold used

    def as_dict(self) -> dict:
        return asdict(self)

    def as_json(self, **extra) -> str:
        """Strict JSON (NaN as null), with ``extra`` fields first."""
        values = {**extra, **asdict(self)}
        return json.dumps({k: None if isinstance(v, float) and math.isnan(v) else v for k, v in values.items()})


class SkillMeter:
    """Accumulates :class:`SkillMetrics` over a run.

    Args:
        target: target point (3,) in m, or None (no success or time to target).
        goal_radius: distance (m, > 0) of the tip from the target that counts as reaching it.
        force_threshold: wall force (N, >= 0) above which time is counted.
        path_length: centreline path length (m, > 0) from the start to the target, for the path ratio.
    """

    def __init__(self, target=None, goal_radius: float = DEFAULT_GOAL_RADIUS,
                 force_threshold: float = DEFAULT_FORCE_THRESHOLD, path_length: float | None = None):
        for key, value, low in (("goal_radius", goal_radius, 0.0), ("force_threshold", force_threshold, None)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0
                    and (low is None or value > low)):
                raise ValueError(f"{key}: must be a finite number {'> 0' if low is not None else '>= 0'} "
                                 f"(got {value!r})")
        if path_length is not None and not (math.isfinite(path_length) and path_length > 0):
            raise ValueError(f"path_length: must be a finite number > 0 m (got {path_length!r})")
        self.target = None if target is None else np.asarray(target, dtype=float).reshape(3)
        self.goal_radius = float(goal_radius)
        self.force_threshold = float(force_threshold)
        self.path_length = path_length
        self.reset()

    def reset(self) -> None:
        self._t0 = self._t = None
        self._tip = None
        self._path = 0.0
        self._reached = math.nan
        self._tip_max = self._tip_int = self._wall_max = self._wall_int = 0.0
        self._above = self._fluoro = 0.0
        self._contacts = 0
        self._in_contact = False

    def update(self, time: float, tip_position, tip_force, contact_forces, fluoroscopy: bool = False) -> None:
        """One sample: simulated ``time`` (s, not decreasing), the tip position (3,) in m, the wall force on the
        tip (3,) in N, the contact forces (M, 3) in N, and whether the fluoroscopy was on over the interval."""
        tip = np.asarray(tip_position, dtype=float).reshape(3)
        f_tip = float(np.linalg.norm(np.asarray(tip_force, dtype=float).reshape(3)))
        cf = np.asarray(contact_forces, dtype=float).reshape(-1, 3)
        f_wall = float(np.linalg.norm(cf, axis=1).max()) if cf.shape[0] else 0.0
        if self._t is None:
            self._t0 = self._t = float(time)
        else:
            dt = max(float(time) - self._t, 0.0)
            self._t = float(time)
            self._path += float(np.linalg.norm(tip - self._tip))
            self._tip_int += f_tip * dt
            self._wall_int += f_wall * dt
            if f_wall > self.force_threshold:
                self._above += dt
            if fluoroscopy:
                self._fluoro += dt
        self._tip = tip
        self._tip_max = max(self._tip_max, f_tip)
        self._wall_max = max(self._wall_max, f_wall)
        touching = f_wall > CONTACT_FORCE_FLOOR
        if touching and not self._in_contact:
            self._contacts += 1
        self._in_contact = touching
        if (self.target is not None and math.isnan(self._reached)
                and np.linalg.norm(tip - self.target) <= self.goal_radius):
            self._reached = self._t - self._t0

    def update_state(self, state, fluoroscopy: bool = False, time: float | None = None) -> None:
        """One sample from a :class:`~catheter_sim_ros.simulation.State`, at ``time`` (s; default the state's
        own, which starts again at a reset: give the run's clock to score across resets)."""
        self.update(state.time if time is None else time, state.tip_position, state.tip_wrench[:3],
                    state.contact_forces, fluoroscopy)

    @property
    def reached(self) -> bool:
        return not math.isnan(self._reached)

    def result(self) -> SkillMetrics:
        duration = 0.0 if self._t is None else self._t - self._t0
        mean = (lambda v: v / duration if duration > 0 else 0.0)
        ratio = self._path / self.path_length if self.path_length else math.nan
        return SkillMetrics(
            success=self.reached, time_to_target=self._reached, duration=duration, tip_path_length=self._path,
            path_ratio=ratio, max_tip_force=self._tip_max, mean_tip_force=mean(self._tip_int),
            max_wall_force=self._wall_max, mean_wall_force=mean(self._wall_int),
            time_above_force_threshold=self._above, wall_contacts=self._contacts, fluoroscopy_time=self._fluoro,
            force_threshold=self.force_threshold)
