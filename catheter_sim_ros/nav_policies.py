"""Scripted policies for :class:`~catheter_sim_ros.nav_env.CatheterNavEnv`: baselines and demonstrators.

:class:`CentrelineFollower` does what a clinician does with a pre-shaped tip: it looks a little ahead along the
centreline path to the target, turns the base until the tip's bend points that way, and pushes while it does.
With ``rotation_offset = pi`` it steers the bend the opposite way (the "wrong rotation" that takes the other
branch).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["CentrelineFollower", "LOOKAHEAD", "MIN_TURN", "ALIGNED_ANGLE", "MIN_BEND"]

#: Distance (m) ahead of the tip's projection on the path whose direction the bend is steered toward: about a
#: lumen diameter, so the fork's direction shows before the tip reaches the carina.
LOOKAHEAD = 0.008
#: The path ahead turning less than this from the catheter (the sine of the angle) is straight on: no steering.
#: Steering toward the centreline itself in a straight vessel would only spin a J tip that rests on the wall.
MIN_TURN = 0.1
#: Below this misalignment (rad) of bend and path the follower pushes at full speed; above it, at a fifth.
ALIGNED_ANGLE = 0.6
#: A tip pointing off the vessel's axis by less than this (the sine of the angle) has no bend to steer: the
#: follower only pushes.
MIN_BEND = 0.02


class CentrelineFollower:
    """Steer a pre-shaped tip along the env's centreline path.

    Args:
        env: the (unwrapped) :class:`~catheter_sim_ros.nav_env.CatheterNavEnv`; its ``path`` is read after each
            reset.
        speed: insertion speed (m/s) while the bend is aligned.
        gain: rotation speed per rad of misalignment (1/s).
        rotation_offset: added to the steering angle (rad); pi steers the bend away from the path.
    """

    def __init__(self, env, speed: float = 0.03, gain: float = 8.0, rotation_offset: float = 0.0):
        self.env = env
        self.speed = float(speed)
        self.gain = float(gain)
        self.rotation_offset = float(rotation_offset)

    def steering_angle(self, obs) -> float:
        """Signed angle (rad) about the catheter's axis from the tip's bend to the direction of the path ahead
        (0 where the tip is straight or the path ahead goes straight on)."""
        pts = np.asarray(obs["tracking"], dtype=float)
        path = self.env.path
        s, _ = path.project(pts[0])
        # both directions are taken across the vessel's axis where the tip is: the bend is where the tip
        # points off the axis, the wish is where the path ahead turns off it
        axis = path.direction_at(s)
        tip = pts[0] - pts[1]
        tip /= np.linalg.norm(tip)
        bend = tip - (tip @ axis) * axis
        ahead = path.direction_at(s + LOOKAHEAD)
        want = ahead - (ahead @ axis) * axis
        if np.linalg.norm(bend) < MIN_BEND or np.linalg.norm(want) < MIN_TURN:
            return 0.0
        return math.atan2(float(axis @ np.cross(bend, want)), float(bend @ want))

    def __call__(self, obs) -> np.ndarray:
        angle = self.steering_angle(obs)
        if angle != 0.0:
            angle = math.atan2(math.sin(angle + self.rotation_offset), math.cos(angle + self.rotation_offset))
        limits = self.env._limits[0]
        rotation = float(np.clip(self.gain * angle, -limits[1], limits[1]))
        speed = self.speed if abs(angle) < ALIGNED_ANGLE else 0.2 * self.speed
        action = np.array([[min(speed, limits[0]), rotation]])
        if self.env.normalize_actions:
            action = action / self.env._limits
        return action.astype(np.float32)
