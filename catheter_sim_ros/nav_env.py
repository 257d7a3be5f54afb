"""``CatheterNav-v0``: a Gymnasium environment for catheter navigation on the :class:`Simulation` façade (no ROS).

    env = gymnasium.make("catheter_sim_ros:CatheterNav-v0", scene="carotid", target="ICA")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([[0.02, 0.0]]))   # m/s, rad/s

Each step holds the action (insertion speed m/s, rotation speed rad/s per instrument) for ``control_period`` s,
stepping the solver every ``tick`` s. The episode ends (``terminated``) when the tip is within ``goal_radius`` of
the target; it is cut short (``truncated``) after ``max_steps``, when the tip has gone past the point of no
return into a branch that is not on the target's path (``no_return_depth`` into it), or when a tick of the
solver fails (``info["solver_failure"]`` says why; never an exception). Targets are branch names of the
scene's vessel graph (:mod:`catheter_sim_ros.vessel_graph`; ``ValueError`` lists them) or points; a list of
them, or None (every branch the insertion point is not in), is sampled at ``reset`` from the seeded generator.
The same seed and actions give the same episode bit for bit.

Reward per step (each weight in :class:`RewardWeights`; every term is in ``info["reward_terms"]``):
``progress`` x path length gained along the centreline path to the target (per m), ``- step`` per step,
``- force`` x wall force above ``force_threshold`` (per N), ``+ success`` on reaching the target.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _register_gymnasium_env
from .fluoroscopy import Fluoroscope, FluoroscopySettings
from .polylines import polyline_at
from .scene import Scene, load_scene
from .simulation import Simulation
from .skill_metrics import DEFAULT_FORCE_THRESHOLD, DEFAULT_GOAL_RADIUS, SkillMeter
from .vessel_graph import DEFAULT_TARGET_DEPTH, VesselGraph

__all__ = ["CatheterNavEnv", "RewardWeights", "ENV_ID", "register", "TRACKING_POINTS", "TRACKING_SPACING"]

ENV_ID = "CatheterNav-v0"
#: Tracking points observed near the tip (the tip first), ``TRACKING_SPACING`` m apart along the catheter:
#: three points 2 mm apart show the tip's position, direction and the bend of a J tip.
TRACKING_POINTS = 3
TRACKING_SPACING = 0.002
#: How far (m) past the junction into a branch off the target's path the tip may go before the episode is cut
#: short: beyond about two lumen diameters a 5 Fr catheter is no longer pulled back out by steering alone.
DEFAULT_NO_RETURN_DEPTH = 0.01
#: Bound (N, N m) of the observed base wrench: two orders of magnitude above what a catheter's base feels.
WRENCH_BOUND = 100.0


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms: ``progress`` per m of path gained, ``step`` per step (a cost),
    ``force`` per N of wall force above the threshold (a cost), ``success`` once on reaching the target."""

    progress: float = 100.0
    step: float = 0.01
    force: float = 10.0
    success: float = 10.0

    def __post_init__(self):
        for key, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"reward_weights.{key}: must be a finite number >= 0 (got {value!r})")


def _positive(key: str, value, low: float = 0.0) -> float:
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value > low):
        raise ValueError(f"{key}: must be a finite number > {low:g} (got {value!r})")
    return float(value)


class CatheterNavEnv(gymnasium.Env):
    """Navigate the catheter's tip to a target in a vessel. See the module docstring.

    Args:
        scene: a built-in scene name, a scene file or a :class:`~catheter_sim_ros.scene.Scene` (or a list of them,
            sampled at reset).
        target: a branch name, a point [x, y, z] in m, a list of those (sampled at reset), or None.
        control_period: seconds one action is held (> 0; a whole number of ticks).
        tick: the solver's step in s (> 0).
        max_steps: steps before the episode is truncated (>= 1).
        normalize_actions: actions in [-1, 1] scaled to the scene's speed limits instead of m/s and rad/s.
        goal_radius: distance (m) of the tip from the target that ends the episode as a success.
        target_depth: depth (m) into a named branch of its target point.
        no_return_depth: depth (m) into a branch off the path that truncates the episode.
        force_threshold: wall force (N) above which the force cost applies.
        reward_weights: a :class:`RewardWeights` or a mapping of its fields.
        fluoroscopy: the virtual C-arm (:class:`~catheter_sim_ros.fluoroscopy.FluoroscopySettings` or a mapping of
            its fields: ``image_size``, ``primary_angle``, ``secondary_angle``, ``noise``, ``blur``, ...) that
            projects the 2D tracking points and renders the images.
        observe_image: add the fluoroscopy image (rows, cols, 1) uint8 to the observation as ``image`` (the
            fluoroscopy is then on for the whole episode, which the fluoroscopy-time metric counts).
        render_mode: None or ``"rgb_array"`` (``render()`` returns the fluoroscopy image as (rows, cols, 3)).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scene="carotid", target=None, control_period: float = 0.1, tick: float = 0.01,
                 max_steps: int = 300, normalize_actions: bool = False, goal_radius: float = DEFAULT_GOAL_RADIUS,
                 target_depth: float = DEFAULT_TARGET_DEPTH, no_return_depth: float = DEFAULT_NO_RETURN_DEPTH,
                 force_threshold: float = DEFAULT_FORCE_THRESHOLD, reward_weights=None, fluoroscopy=None,
                 observe_image: bool = False, render_mode=None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array' (got {render_mode!r})")
        self.render_mode = render_mode
        self.observe_image = bool(observe_image)
        self.tick = _positive("tick", tick)
        period = _positive("control_period", control_period)
        self.ticks_per_step = max(1, int(round(period / self.tick)))
        if abs(self.ticks_per_step * self.tick - period) > 1e-9 * period:
            raise ValueError(f"control_period: must be a whole number of ticks of {self.tick:g} s "
                             f"(got {control_period!r})")
        self.control_period = period
        self.metadata = {**self.metadata, "render_fps": 1.0 / period}     # a frame per step
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
            raise ValueError(f"max_steps: must be an integer >= 1 (got {max_steps!r})")
        self.max_steps = int(max_steps)
        self.normalize_actions = bool(normalize_actions)
        self.goal_radius = _positive("goal_radius", goal_radius)
        self.target_depth = float(target_depth)
        self.no_return_depth = _positive("no_return_depth", no_return_depth)
        self.force_threshold = float(force_threshold)
        if not (math.isfinite(self.force_threshold) and self.force_threshold >= 0):
            raise ValueError(f"force_threshold: must be a finite number >= 0 N (got {force_threshold!r})")
        if reward_weights is None:
            reward_weights = RewardWeights()
        elif isinstance(reward_weights, dict):
            unknown = set(reward_weights) - set(asdict(RewardWeights()))
            if unknown:
                raise ValueError(f"reward_weights: unknown terms {sorted(unknown)} "
                                 f"(terms: {', '.join(asdict(RewardWeights()))})")
            reward_weights = RewardWeights(**reward_weights)
        elif not isinstance(reward_weights, RewardWeights):
            raise ValueError(f"reward_weights: must be a RewardWeights or a mapping (got {reward_weights!r})")
        self.weights = reward_weights

        given = [scene] if isinstance(scene, (str, Scene)) else list(scene)
        if not given or not all(isinstance(n, (str, Scene)) for n in given):
            raise ValueError(f"scene: must be a scene name or path, or a list of them (got {scene!r})")
        self._scenes = {}
        names = []
        for n in given:
            sc = n if isinstance(n, Scene) else load_scene(n)
            name = sc.name if isinstance(n, Scene) else n
            graph = VesselGraph(sc.centerlines) if sc.centerlines else None
            self._scenes[name] = (sc, graph)
            names.append(name)
        self._scene_names = names
        first, _ = self._scenes[names[0]]
        for n in names[1:]:
            if self._device_limits(self._scenes[n][0]) != self._device_limits(first):
                raise ValueError("scene: scenes sampled in one environment must share their instruments' number and "
                                 "speed limits (the action space)")
        # the targets each scene offers, checked now so that a bad name fails here, not at a later reset
        self._targets = {n: self._scene_targets(n, target) for n in names}
        if fluoroscopy is None:
            fluoroscopy = FluoroscopySettings()
        elif isinstance(fluoroscopy, dict):
            fields = set(FluoroscopySettings.__dataclass_fields__)
            unknown = set(fluoroscopy) - fields
            if unknown:
                raise ValueError(f"fluoroscopy: unknown keys {sorted(unknown)} (keys: {', '.join(sorted(fields))})")
            fluoroscopy = FluoroscopySettings(**fluoroscopy)
        elif not isinstance(fluoroscopy, FluoroscopySettings):
            raise ValueError(f"fluoroscopy: must be a FluoroscopySettings or a mapping (got {fluoroscopy!r})")
        self.fluoroscopy = fluoroscopy
        self._scopes: dict[str, Fluoroscope] = {}
        self._sims: dict[str, Simulation] = {}

        # one action row per device: a coaxial scene's instruments, outermost first, each at its own limits
        self._instrument_names = tuple(i.name for i in first.instruments)
        self.n_instruments = max(len(self._instrument_names), 1)
        self._limits = np.array(self._device_limits(first))
        bound = np.ones_like(self._limits) if self.normalize_actions else self._limits
        self.action_space = spaces.Box(-bound.astype(np.float32), bound.astype(np.float32), dtype=np.float32)
        # bounded spaces (check_env warns on infinite ones): positions within the catheter's length of the
        # vessel, pixels within an image's size of the image, wrenches within WRENCH_BOUND
        reach = max(sc.rod.length for sc, _ in self._scenes.values())
        corners = np.vstack([self._extent(sc, graph) for sc, graph in self._scenes.values()])
        lo = np.broadcast_to(corners.min(axis=0) - reach, (TRACKING_POINTS, 3)).astype(np.float32)
        hi = np.broadcast_to(corners.max(axis=0) + reach, (TRACKING_POINTS, 3)).astype(np.float32)
        self._pixel_bound = float(max(fluoroscopy.image_size))
        act_lo, act_hi = self.action_space.low, self.action_space.high
        self._device_high = np.array([[reach, math.pi]] * self.n_instruments, dtype=np.float32)
        self.observation_space = spaces.Dict({
            "tracking": spaces.Box(lo, hi, dtype=np.float32),
            "tracking_2d": spaces.Box(-self._pixel_bound, 2 * self._pixel_bound, (TRACKING_POINTS, 2), np.float32),
            "tip_direction": spaces.Box(-1.0, 1.0, (3,), np.float32),
            # an inner instrument may be parked behind the insertion point
            "device": spaces.Box(np.array([[0.0 if i == 0 else -reach, -math.pi] for i in range(self.n_instruments)],
                                          dtype=np.float32), self._device_high, dtype=np.float32),
            "base_wrench": spaces.Box(-WRENCH_BOUND, WRENCH_BOUND, (6,), np.float32),
            "target": spaces.Box(lo[0], hi[0], dtype=np.float32),
            "last_action": spaces.Box(act_lo, act_hi, dtype=np.float32),
            **({"image": spaces.Box(0, 255, (*fluoroscopy.image_size, 1), np.uint8)} if self.observe_image else {}),
        })
        self._obs_low, self._obs_high = lo, hi
        self._scene_name = None

    @staticmethod
    def _device_limits(sc) -> list:
        """Per device (a coaxial scene's instruments, else the one catheter): [max speed m/s, max rotation
        speed rad/s]."""
        if sc.instruments:
            return [[i.max_speed, i.max_rotation_speed] for i in sc.instruments]
        return [[sc.insertion.max_speed, sc.insertion.max_rotation_speed]]

    @staticmethod
    def _extent(sc, graph) -> np.ndarray:
        """Two corners (2, 3) of a box holding the scene's vessel and insertion point (m)."""
        pts = [sc.insertion.point[None]]
        if graph is not None:
            pts.append(graph.points)
        elif sc.wall is not None:
            pts.append(np.vstack(sc.wall.bounds()))
        pts = np.vstack(pts)
        return np.stack([pts.min(axis=0), pts.max(axis=0)])

    # -- targets ------------------------------------------------------------------------------------------
    def _scene_targets(self, name: str, spec) -> list[tuple[str, np.ndarray]]:
        """(label, point) of every target ``spec`` gives in scene ``name``."""
        sc, graph = self._scenes[name]
        if spec is None:
            if graph is None:
                raise ValueError(f"target: scene {name!r} has no vessel graph; give the target as a point")
            start = graph.locate(sc.insertion.point).branch
            return [(b, graph.target(b, self.target_depth)) for b in graph.names if b != start]
        items = [spec] if isinstance(spec, str) or (np.ndim(spec) == 1 and len(spec) == 3
                                                    and not isinstance(spec[0], str)) else list(spec)
        out = []
        for item in items:
            if isinstance(item, str):
                if graph is None:
                    raise ValueError(f"target: scene {name!r} has no vessel graph, so no branch {item!r}; "
                                     "give the target as a point [x, y, z]")
                k = graph.resolve(item)
                out.append((graph.names[k], graph.target(item, self.target_depth)))
            else:
                p = np.asarray(item, dtype=float)
                if p.shape != (3,) or not np.all(np.isfinite(p)):
                    raise ValueError(f"target: a point must be three finite numbers in m (got {item!r})")
                out.append(("point", p))
        if not out:
            raise ValueError("target: the list of targets is empty")
        return out

    # -- gymnasium API ------------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"target", "scene"}
        if unknown:
            raise ValueError(f"reset options: unknown keys {sorted(unknown)} (keys: target, scene)")
        name = options.get("scene")
        if name is None:
            name = self._scene_names[int(self.np_random.integers(len(self._scene_names)))]
        elif name not in self._scenes:
            raise ValueError(f"reset options.scene: {name!r} is not one of {self._scene_names}")
        targets = self._scene_targets(name, options["target"]) if "target" in options else self._targets[name]
        label, point = targets[int(self.np_random.integers(len(targets)))]
        sc, graph = self._scenes[name]
        if name not in self._sims:
            self._sims[name] = Simulation(sc)
        self.sim = self._sims[name]
        self._scene_name, self.graph = name, graph
        self.target_label, self.target_point = label, point
        state = self.sim.reset()
        self.path = graph.path(sc.insertion.point, point) if graph is not None else None
        self._on_path = set(self.path.branches) if self.path is not None else set()
        if name not in self._scopes:
            self._scopes[name] = Fluoroscope.for_scene(sc, self.fluoroscopy, extra_points=point)
        self.scope = self._scopes[name]
        self.camera = self.scope.camera
        self._image = None
        # the images' noise has a generator of its own (seeded from the episode's), so that rendering or not
        # leaves the episode's other draws unchanged
        self._image_rng = np.random.default_rng(int(self.np_random.integers(2 ** 63)))
        self.meter = SkillMeter(point, self.goal_radius, self.force_threshold,
                                self.path.length if self.path is not None else None)
        self.meter.update_state(state, fluoroscopy=self.observe_image)
        self._steps = 0
        self._last_action = np.zeros((self.n_instruments, 2))
        self._distance = self._to_go(state)
        return self._observation(state), self._info(state, {}, "")

    def step(self, action):
        a = np.asarray(action, dtype=float)
        if a.size != 2 * self.n_instruments:
            raise ValueError(f"action: must have shape {self.action_space.shape} (got {a.shape})")
        a = a.reshape(self.n_instruments, 2)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action: must be finite (got {a.tolist()})")
        a = np.clip(a, self.action_space.low, self.action_space.high)     # out-of-space actions are clipped
        rates = a * self._limits if self.normalize_actions else a
        self._last_action = a
        for k, name in enumerate(self._instrument_names or (None,)):
            self.sim.command(insertion_rate=float(rates[k, 0]), rotation_rate=float(rates[k, 1]), instrument=name)
        failure = ""
        force_excess = 0.0
        state = self.sim.state
        for _ in range(self.ticks_per_step):
            state = self.sim.step(self.tick)
            self.meter.update_state(state, fluoroscopy=self.observe_image)
            if state.contact_forces.size:
                force_excess = max(force_excess, float(np.linalg.norm(state.contact_forces, axis=1).max())
                                   - self.force_threshold)
            if not state.converged and not state.relaxing:
                failure = state.message or "the solver did not converge"
                break
            if self.meter.reached:
                break
        self._steps += 1
        distance = self._to_go(state)
        w = self.weights
        terms = {"progress": w.progress * (self._distance - distance), "step": -w.step,
                 "force": -w.force * max(force_excess, 0.0),
                 "success": w.success if self.meter.reached else 0.0}
        self._distance = distance
        terminated = self.meter.reached
        wrong = self._wrong_branch(state)
        truncated = not terminated and (bool(failure) or wrong is not None or self._steps >= self.max_steps)
        info = self._info(state, terms, failure)
        info["wrong_branch"] = wrong
        if terminated or truncated:
            info["metrics"] = self.meter.result()
        return self._observation(state), float(sum(terms.values())), terminated, truncated, info

    # -- pieces -------------------------------------------------------------------------------------------
    def _to_go(self, state) -> float:
        """Path length (m) left to the target (Euclidean distance without a vessel graph)."""
        if self.path is None:
            return float(np.linalg.norm(state.tip_position - self.target_point))
        return self.path.remaining(state.tip_position)

    def _wrong_branch(self, state) -> str | None:
        """The branch off the target's path the tip is in, past the point of no return, else None."""
        if self.graph is None:
            return None
        loc = self.graph.locate(state.tip_position)
        if loc.branch in self._on_path or not loc.inside:
            return None
        return loc.branch if loc.arc > self.no_return_depth else None

    @staticmethod
    def _tracking(arc_length: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """TRACKING_POINTS points (k, 3) along the catheter from the tip back, TRACKING_SPACING apart."""
        s = arc_length
        return polyline_at(s, positions, s[-1] - TRACKING_SPACING * np.arange(TRACKING_POINTS))

    def _observation(self, state) -> dict:
        if state.instruments:
            inserted = [i.inserted_length for i in state.instruments.values()]
            rotation = [i.base_rotation for i in state.instruments.values()]
        else:
            inserted, rotation = state.inserted_length, state.base_rotation
        obs = self.observe(state.arc_length, state.positions, state.rotations[-1][:, 0], inserted, rotation,
                           state.base_wrench, self._last_action)
        if self.observe_image:
            obs["image"] = self._fluoroscopy_image(state)[..., None]
        return obs

    def observe(self, arc_length, positions, tip_direction, inserted_length, base_rotation, base_wrench,
                last_action) -> dict:
        """The observation (without the image) of a catheter state given as arrays, in this episode (target,
        C-arm): what :meth:`step` returns, and what ``catheter_log export --format dataset`` builds from a log.
        ``inserted_length`` and ``base_rotation``: one value per device (a coaxial scene's instruments)."""
        pts = self._tracking(np.asarray(arc_length, dtype=float), np.asarray(positions, dtype=float))
        f32 = (lambda v: np.asarray(v, dtype=np.float32))
        b = self._pixel_bound
        inserted = np.asarray(inserted_length, dtype=float).reshape(-1)
        rotation = [math.remainder(float(r), 2.0 * math.pi) for r in np.asarray(base_rotation).reshape(-1)]
        device = np.column_stack((inserted, rotation))                   # rotation in [-pi, pi]
        return {
            "tracking": np.clip(f32(pts), self._obs_low, self._obs_high),
            "tracking_2d": np.clip(f32(np.nan_to_num(self.camera.project(pts), nan=-b)), -b, 2 * b),
            "tip_direction": np.clip(f32(tip_direction), -1.0, 1.0),
            "device": np.clip(f32(device), self.observation_space["device"].low, self._device_high),
            "base_wrench": np.clip(f32(base_wrench), -WRENCH_BOUND, WRENCH_BOUND),
            "target": np.clip(f32(self.target_point), self._obs_low[0], self._obs_high[0]),
            "last_action": np.clip(f32(last_action).reshape(self.n_instruments, 2), self.action_space.low,
                                   self.action_space.high),
        }

    def _fluoroscopy_image(self, state) -> np.ndarray:
        """The C-arm's image (rows, cols) uint8 of this state (noise drawn from the env's seeded generator)."""
        self._image = self.scope.render_state(state, self.sim.scene.rod, rng=self._image_rng)
        return self._image

    def render(self):
        """The fluoroscopy image of the current state as (rows, cols, 3) uint8 (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        image = self._image if self.observe_image and self._image is not None else \
            self._fluoroscopy_image(self.sim.state)
        return np.repeat(image[..., None], 3, axis=2)

    def _info(self, state, terms: dict, failure: str) -> dict:
        return {"scene": self._scene_name, "target": self.target_label, "time": state.time,
                "distance_to_go": self._distance, "branch": None if self.graph is None
                else self.graph.branch_at(state.tip_position), "reward_terms": terms,
                "solver_failure": failure, "converged": state.converged}


def register() -> None:
    """Register ``CatheterNav-v0`` with Gymnasium (idempotent; ``import catheter_sim_ros`` already does)."""
    _register_gymnasium_env()
