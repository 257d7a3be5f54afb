"""The ROS-free façade the node and the tools drive (DESIGN.md, "The Simulation façade").

    sim = Simulation.from_yaml("helix_tube")          # built-in name, path, or Simulation.from_dict
    sim.command(insertion_rate=0.01)                  # velocity mode (m/s, rad/s) ...
    sim.command(insertion=0.03, rotation=1.57)        # ... or position mode (rate-limited targets)
    state = sim.step(0.01)                            # advance 10 ms of simulated time

The device (insertion length ``L`` and base rotation ``theta``) follows the commands within the
speed limits and within ``[min_length, catheter length]``. Each step then brings the rod to the
equilibrium for the new ``(L, theta)``:

* ``solver.name: newton`` (default): per-tick pseudo-transient Newton warm-started from the previous
  equilibrium, with a fixed iteration budget (the real-time path);
* ``bdf`` / ``radau`` / ``rk45``: the thesis' damped fictitious-time integration (5.21) over the
  step, with s(t) and R(s) interpolated linearly inside it (§5.5).

A step that fails (budget exhausted, integrator failure, non-finite values) never raises: the
returned state says ``converged=False`` with a message, shows the last good equilibrium, and the next
step starts from it again.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .kinematics import base_pose
from .quasi_static import QuasiStaticRod
from .scene import Scene, load_scene, scene_from_dict

__all__ = ["Simulation", "State"]

#: Budget of the fold relaxation in residual evaluations (a Jacobian counts 5). A count, not a wall-clock
#: limit, so that the same commands give the same states on any machine and under any load.
RELAX_EVALUATIONS = 2500


def _finite_number(v) -> bool:
    """A finite real scalar (Python or numpy), not a bool."""
    return (not isinstance(v, (bool, np.bool_)) and isinstance(v, (int, float, np.integer, np.floating))
            and math.isfinite(v))


@dataclass
class State:
    """Snapshot after a step (SI units, world frame; see DESIGN.md)."""

    time: float
    inserted_length: float
    base_rotation: float
    insertion_rate: float
    rotation_rate: float
    arc_length: np.ndarray          # (N,) distance from the insertion point along the rod
    positions: np.ndarray           # (N, 3)
    rotations: np.ndarray           # (N, 3, 3)
    contact_points: np.ndarray      # (M, 3) nodes that penetrate the wall (gap > 0)
    contact_forces: np.ndarray      # (M, 3) wall force on the catheter there
    contact_gaps: np.ndarray        # (M,) Taubin distance (m), > 0 is penetration
    base_wrench: np.ndarray         # (6,) force, torque the catheter applies on the device
    tip_wrench: np.ndarray          # (6,) wall force (and zero moment) on the tip node
    converged: bool
    iterations: int
    residual: float
    wall_time: float
    message: str = ""
    solver: str = "newton"
    q: np.ndarray = field(default=None, repr=False)

    @property
    def tip_position(self) -> np.ndarray:
        return self.positions[-1]

    @property
    def max_penetration(self) -> float:
        return float(self.contact_gaps.max()) if self.contact_gaps.size else 0.0


class Simulation:
    """Quasi-static catheter simulation of one scene."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.solver = QuasiStaticRod(scene.rod, scene.basis, scene.wall, scene.contact, scene.loads)
        self.reset()

    # -- construction ----------------------------------------------------------------------------
    @classmethod
    def from_yaml(cls, name_or_path: str) -> "Simulation":
        return cls(load_scene(name_or_path))

    @classmethod
    def from_dict(cls, data: dict, name: str = "scene") -> "Simulation":
        return cls(scene_from_dict(copy.deepcopy(data), name))

    @property
    def length(self) -> float:
        return self.scene.rod.length

    # -- commands -----------------------------------------------------------------------------------
    def command(self, insertion_rate: float | None = None, rotation_rate: float | None = None,
                insertion: float | None = None, rotation: float | None = None) -> None:
        """Velocity mode (``insertion_rate`` m/s, ``rotation_rate`` rad/s, clamped to the limits) or
        position mode (absolute ``insertion`` m, clamped to ``[min_length, length]``, and
        ``rotation`` rad, reached at the speed limits). Non-finite values raise ``ValueError``
        and change nothing."""
        vel = insertion_rate is not None or rotation_rate is not None
        pos = insertion is not None or rotation is not None
        if vel and pos:
            raise ValueError("command: give either rates (insertion_rate, rotation_rate) or targets "
                             "(insertion, rotation), not both")
        for key, v in (("insertion_rate", insertion_rate), ("rotation_rate", rotation_rate),
                       ("insertion", insertion), ("rotation", rotation)):
            if v is not None and not _finite_number(v):
                raise ValueError(f"command.{key}: must be a finite number (got {v!r})")
        ins = self.scene.insertion
        if vel:
            self._mode = "velocity"
            if insertion_rate is not None:
                self._rates[0] = float(np.clip(insertion_rate, -ins.max_speed, ins.max_speed))
            if rotation_rate is not None:
                self._rates[1] = float(np.clip(rotation_rate, -ins.max_rotation_speed, ins.max_rotation_speed))
        elif pos:
            self._mode = "position"
            if insertion is not None:
                self._targets[0] = float(np.clip(insertion, ins.min_length, self.length))
            if rotation is not None:
                self._targets[1] = float(rotation)

    def move_to(self, insertion: float | None = None, rotation: float | None = None, dt: float = 0.05,
                max_time: float = 600.0) -> State:
        """Drive the device to an absolute pose at the speed limits (position mode), stepping
        ``dt``, and return the state on arrival (or after ``max_time`` s of simulated time)."""
        self.command(insertion=insertion, rotation=rotation)
        state = self.state
        for _ in range(max(1, int(math.ceil(max_time / dt)))):
            state = self.step(dt)
            if abs(self._device[0] - self._targets[0]) < 1e-12 and abs(self._device[1] - self._targets[1]) < 1e-12:
                break
        return state

    def _advance_device(self, dt: float) -> tuple[float, float, float, float]:
        ins = self.scene.insertion
        L, th = self._device
        if self._mode == "velocity":
            vL, vth = self._rates
        else:
            dL = self._targets[0] - L
            dth = self._targets[1] - th
            vL = float(np.clip(dL / dt, -ins.max_speed, ins.max_speed))
            vth = float(np.clip(dth / dt, -ins.max_rotation_speed, ins.max_rotation_speed))
        L_new = float(np.clip(L + vL * dt, ins.min_length, self.length))
        vL = (L_new - L) / dt
        return L_new, th + vth * dt, vL, vth

    # -- stepping -----------------------------------------------------------------------------------
    def reset(self) -> State:
        """Back to the initial state of the scene (straight or pre-shaped rod at rest)."""
        ins = self.scene.insertion
        self.time = 0.0
        self._mode = "velocity"
        self._rates = [0.0, 0.0]
        self._device = [ins.initial_length, ins.initial_rotation]
        self._targets = [ins.initial_length, ins.initial_rotation]
        self._q = np.zeros(self.solver.size)
        self._good = (ins.initial_length, ins.initial_rotation)
        self._anchor = None
        self._prev = None
        self.solver.nfev = self.solver.njev = 0
        result = self._solve(ins.initial_length, ins.initial_rotation, self._q, None)
        self._commit(result)          # the initial state is the first "good" one, converged or not
        self.state = self._make_state(result, 0.0, 0.0, 0.0)
        return self.state

    def pose(self, rotation: float) -> np.ndarray:
        ins = self.scene.insertion
        return base_pose(ins.point, ins.frame, rotation)

    def _anchors_for(self, inserted_length: float) -> np.ndarray | None:
        """Friction anchors of the contact nodes at ``inserted_length``, interpolated in material
        coordinate from the previous equilibrium's anchors (:meth:`_next_anchors`); material that
        was still behind the insertion point sat on the insertion axis."""
        if self._anchor is None or self.scene.contact.friction == 0.0 or self.scene.wall is None:
            return None
        X_prev, r_prev, s_prev = self._anchor
        grid = self.solver.prepare(inserted_length)[0]
        Xc = grid.X[grid.contact]
        ins = self.scene.insertion
        out = np.empty((Xc.shape[0], 3))
        behind = Xc < s_prev
        out[behind] = ins.point + np.outer(Xc[behind] - s_prev, ins.direction)
        for i in range(3):
            out[~behind, i] = np.interp(Xc[~behind], X_prev, r_prev[:, i])
        return out

    def _solve(self, L: float, theta: float, q0: np.ndarray, anchors, L0=None, theta0=None, dt=None):
        cfg = self.scene.solver
        g1 = self.pose(theta)
        if cfg.name == "newton" or dt is None:
            res = self.solver.equilibrium(q0, L, g1, anchors, cfg.equilibrium)
            return dict(q=res.q, ev=res.evaluation, converged=res.converged, iterations=res.iterations,
                        residual=res.residual, message=res.message, L=L, theta=theta, anchors=anchors)
        method = {"bdf": "BDF", "radau": "Radau", "rk45": "RK45"}[cfg.name]

        def boundary(t):
            a = min(max(t / dt, 0.0), 1.0)
            return L0 + a * (L - L0), self.pose(theta0 + a * (theta - theta0))

        nfev0 = self.solver.nfev
        sol = self.solver.integrate(q0, (0.0, dt), boundary, cfg.damping, method, cfg.jacobian,
                                    rtol=cfg.rtol, atol=cfg.atol, anchors=anchors)
        ok = sol is not None and sol.success and np.all(np.isfinite(sol.y[:, -1]))
        q = sol.y[:, -1] if ok else q0
        ev = self.solver.evaluate(q, L if ok else L0, g1 if ok else self.pose(theta0), anchors, jacobian=False)
        residual = self.solver.residual_norms(ev, L if ok else L0)[1]
        return dict(q=q, ev=ev, converged=bool(ok), iterations=self.solver.nfev - nfev0,
                    residual=residual, message="" if ok else f"{method} integration failed: "
                    f"{getattr(sol, 'message', 'time limit')}", L=L if ok else L0,
                    theta=theta if ok else theta0, anchors=anchors)

    def step(self, dt: float) -> State:
        """Advance ``dt`` seconds (> 0) of simulated time and return the new state."""
        if not _finite_number(dt) or dt <= 0:
            raise ValueError(f"step: dt must be a finite number > 0 s (got {dt!r})")
        start = time.perf_counter()
        L, th, vL, vth = self._advance_device(dt)
        self._device = [L, th]
        self.time += dt
        L0, th0 = self._good
        try:
            result = self._advance_equilibrium(L0, th0, L, th, dt)
        except Exception as exc:  # noqa: BLE001 - a failed solve must never escape step()
            result = dict(converged=False, message=f"solver error: {type(exc).__name__}: {exc}")
        wall = time.perf_counter() - start
        if not result.get("converged"):
            failed = result
            result = dict(self._last_good)
            result.update(converged=False, message=failed.get("message", ""),
                          iterations=failed.get("iterations", 0), residual=failed.get("residual", math.inf))
        self.state = self._make_state(result, vL, vth, wall)
        return self.state

    def _advance_equilibrium(self, L0: float, th0: float, L: float, th: float, dt: float) -> dict:
        """Move the equilibrium from the device pose (L0, th0) to (L, th).

        Newton path: substeps keep the insertion change per solve below half a contact-node
        spacing; a substep that does not converge is bisected (down to 1/16 of its length) until
        the tick's budget of 4 x max_iterations is spent, because penalty contact converges from
        a small neighbourhood only where a node is about to touch the wall. The ODE path
        integrates the whole step at once."""
        if self.scene.solver.name != "newton":
            result = self._solve(L, th, self._q, self._anchors_for(L), L0, th0, dt)
            if result["converged"]:
                self._commit(result)
            return result
        spacing = L / max(self.scene.contact.nodes - 1, 1)
        n_sub = max(1, int(math.ceil(abs(L - L0) / (0.5 * spacing))), int(math.ceil(abs(th - th0) / 0.2)))
        nominal = 1.0 / n_sub
        frac, width = 0.0, nominal
        budget = 4 * self.scene.solver.equilibrium.max_iterations
        used = 0
        result = None
        while frac < 1.0 - 1e-12:
            f = min(frac + width, 1.0)
            Li, thi = L0 + (L - L0) * f, th0 + (th - th0) * f
            result = self._solve(Li, thi, self._predict(Li, thi), self._anchors_for(Li))
            used += result["iterations"]
            if result["converged"]:
                self._commit(result)
                frac, width = f, min(2.0 * width, nominal)
                continue
            if width <= nominal / 16.0 or used >= budget:
                result = self._relax(Li, thi, result)
                used += result.pop("relax_evaluations", 0)
                if result["converged"]:
                    self._commit(result)
                    frac, width = f, min(2.0 * width, nominal)
                    continue
                break
            width *= 0.5
        result["iterations"] = used
        return result

    def _relax(self, L: float, theta: float, failed: dict) -> dict:
        """Last resort for a substep Newton cannot finish (a fold of the equilibrium path: the rod
        snaps to another branch as contact moves between nodes): follow the damped flow (5.21)
        from the last good equilibrium with an implicit BDF integrator over 20 relaxation times,
        then polish with Newton."""
        anchors = self._anchors_for(L)
        mu = 1.0
        sol = self.solver.integrate(self._q, (0.0, 20.0 * mu), lambda t: (L, self.pose(theta)), mu,
                                    "BDF", "analytic", rtol=1e-6, atol=1e-9, anchors=anchors,
                                    max_evaluations=RELAX_EVALUATIONS)
        if sol is None or not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            failed["message"] += "; relaxation failed"
            return failed
        res = self._solve(L, theta, sol.y[:, -1], anchors)
        res["relax_evaluations"] = int(sol.nfev)
        if not res["converged"]:
            res["message"] = "relaxation did not reach equilibrium: " + res["message"]
        return res

    def _predict(self, L: float, theta: float) -> np.ndarray:
        """Secant predictor: extrapolate q along the last device motion (the Newton start for the
        real-time path; it halves the iterations of a steady advance)."""
        if self._prev is None or self.scene.solver.name != "newton":
            return self._q
        (L1, th1), (Lm, thm, qm) = self._good, self._prev
        d_old = np.array([(L1 - Lm) / 0.01, th1 - thm])
        d_new = np.array([(L - L1) / 0.01, theta - th1])
        n2 = float(d_old @ d_old)
        if n2 < 1e-18:
            return self._q
        ratio = min(max(float(d_new @ d_old) / n2, 0.0), 2.0)
        return self._q + ratio * (self._q - qm)

    def _commit(self, result: dict) -> None:
        if result["L"] != self._good[0] or result["theta"] != self._good[1]:
            self._prev = (self._good[0], self._good[1], self._q)
        self._q = result["q"]
        self._good = (result["L"], result["theta"])
        self._anchor = self._next_anchors(result)
        self._last_good = result

    def _next_anchors(self, result: dict):
        """Friction anchors for the next solve, at this equilibrium's contact nodes.

        The anchor trails the node by the elastic part of its tangential slip, capped at three slip
        lengths (a return mapping): a node that sticks keeps its friction force from tick to tick,
        and a sliding one restarts near the Coulomb limit (3/sqrt(10) of it). Without this the
        friction force would depend on how far a node slides per tick, i.e. on the tick rate."""
        grid = self.solver.prepare(result["L"])[0]
        Xc = grid.X[grid.contact].copy()
        rc = result["ev"].kin.positions[grid.contact]
        used = result.get("anchors")
        if used is None or self.scene.wall is None or self.scene.contact.friction == 0.0:
            return Xc, rc.copy(), grid.s
        w = self.scene.wall.evaluate(rc, hessian=False).normal
        u = rc - used
        u -= np.einsum("mi,mi->m", u, w)[:, None] * w
        norm = np.linalg.norm(u, axis=1)
        cap = 3.0 * self.scene.contact.slip_length
        scale = np.where(norm > cap, cap / np.maximum(norm, 1e-300), 1.0)
        return Xc, rc - u * scale[:, None], grid.s

    def _make_state(self, result: dict, vL: float, vth: float, wall: float) -> State:
        ev = result["ev"]
        grid = self.solver.prepare(result["L"])[0]
        pos = ev.kin.positions
        contact_idx = grid.contact
        gap = ev.gap
        active = gap > 0
        tip_force = ev.contact_force[-1] if ev.contact_force.size else np.zeros(3)
        return State(
            time=self.time, inserted_length=float(result["L"]), base_rotation=float(result["theta"]),
            insertion_rate=vL, rotation_rate=vth, arc_length=grid.X - grid.s, positions=pos.copy(),
            rotations=ev.kin.rotations.copy(), contact_points=pos[contact_idx][active].copy(),
            contact_forces=ev.contact_force[active].copy(), contact_gaps=gap[active].copy(),
            base_wrench=ev.base_wrench.copy(), tip_wrench=np.concatenate((tip_force, np.zeros(3))),
            converged=bool(result["converged"]), iterations=int(result.get("iterations", 0)),
            residual=float(result.get("residual", math.nan)), wall_time=wall,
            message=result.get("message", ""), solver=self.scene.solver.name, q=result["q"].copy())
