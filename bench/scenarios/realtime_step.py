"""Real-time stepping at 100 Hz ticks (the teleoperation path): steady advance, and the demo's advance-and-twist."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros import Simulation
from catheter_sim_ros.profile import DEMO_PROFILE, load_profile


def _advance(name: str, start_length: float, end_length: float | None, overrides: dict | None = None):
    """Ticks of 10 ms: at 10 mm/s from ``start_length`` to ``end_length``, or (``end_length=None``)
    the README demo's advance-and-twist profile from the scene's initial state; ``overrides`` maps scene sections
    (``solver``, ``contact``) to settings that replace the scene's."""
    if overrides:
        import yaml

        from catheter_sim_ros.scene import find_scene

        path = find_scene(name)
        data = yaml.safe_load(path.read_text())
        for section, settings in overrides.items():
            data.setdefault(section, {}).update(settings)
        sim = Simulation.from_dict(data, base_dir=path.parent)
    else:
        sim = Simulation.from_yaml(name)
    dt = 0.01
    if end_length is None:
        profile = load_profile(DEMO_PROFILE)
        n = int(round(profile.duration / dt))
        rates = [(seg.insertion_rate or 0.0, seg.rotation_rate or 0.0)
                 for seg in (profile.at((k + 0.5) * dt)[1] for k in range(n))]
    else:
        sim.move_to(insertion=start_length)                      # untimed approach to the start
        n = int(round((end_length - start_length) / 0.01 / dt))
        rates = [(0.01, 0.0)] * n
    ticks = _Ticks()
    wall0 = time.perf_counter()
    for v, w in rates:
        sim.command(insertion_rate=v, rotation_rate=w)
        ticks.add(sim.step(dt))
    return (sim, *ticks.arrays(), n * dt, time.perf_counter() - wall0, ticks.tips)


class _Ticks:
    """Per-tick wall time, iterations, converged / relaxing flags and tip positions of a run."""

    def __init__(self):
        self.times, self.its, self.conv, self.relaxing, self.tips = [], [], [], [], []

    def add(self, st) -> None:
        self.times.append(st.wall_time)
        self.its.append(st.iterations)
        self.conv.append(st.converged)
        self.relaxing.append(st.relaxing)
        self.tips.append(st.tip_position.tolist())

    def arrays(self):
        return np.array(self.times), np.array(self.its), np.array(self.conv), np.array(self.relaxing)


#: The coaxial case's command sequence: (seconds, {instrument: (insertion m/s, rotation rad/s)}): the wire leads
#: out of the catheter, the catheter follows over it, both advance, the wire is pulled back into the catheter
#: (whose J recovers) and the catheter is turned.
COAXIAL_SEQUENCE = ((2.0, {"guidewire": (0.01, 0.0)}),
                    (1.0, {"guidewire": (0.0, 0.0), "catheter": (0.01, 0.0)}),
                    (2.0, {"guidewire": (0.01, 0.0), "catheter": (0.01, 0.0)}),
                    (1.5, {"guidewire": (-0.02, 0.0), "catheter": (0.0, 0.0)}),
                    (1.0, {"guidewire": (0.0, 0.0), "catheter": (0.0, 1.0)}))


def _coaxial(name: str = "carotid_wire_catheter"):
    """Ticks of 10 ms through :data:`COAXIAL_SEQUENCE` on the coaxial scene ``name``; returns what
    :func:`_advance` does."""
    sim = Simulation.from_yaml(name)
    dt = 0.01
    ticks = _Ticks()
    wall0 = time.perf_counter()
    n = 0
    for seconds, commands in COAXIAL_SEQUENCE:
        for instrument, (v, w) in commands.items():
            sim.command(insertion_rate=v, rotation_rate=w, instrument=instrument)
        for _ in range(int(round(seconds / dt))):
            ticks.add(sim.step(dt))
            n += 1
    return (sim, *ticks.arrays(), n * dt, time.perf_counter() - wall0, ticks.tips)


def run(quick: bool = False) -> dict:
    """(a) rubber rod in the helical tube, (b) thesis catheter in a curved tube, both advanced at
    10 mm/s; (c) the default scene (J-tip catheter in the carotid bifurcation) driven by the README
    demo's 20 s advance-and-twist profile; (b) and (c) also with a tight work budget per tick
    (``solver.tick_work: 24``), and (c) with contact at the deepest point between the nodes
    (``contact.closest_point``, its cost). Per-tick wall time; ticks relaxing through a fold or carrying a solve on
    (the device held while the rod settles over a few ticks) are counted apart from converged and failed ones.
    The closest-point case is reported, not part of ``passed``: it is an option for accuracy, not the
    real-time default. (d) The coaxial scene (a 5 Fr J catheter over a 0.035 in wire) through
    :data:`COAXIAL_SEQUENCE`, each instrument commanded on its own."""
    cases = {"helix_rubber_rod": ("helix_tube", 0.25, 0.45 if quick else 0.69, None),
             "catheter_curved_tube": ("catheter_tube", 0.005, 0.05 if quick else 0.095, None),
             "carotid_advance_twist": ("carotid", 0.005, None, None),
             "catheter_curved_tube_work24": ("catheter_tube", 0.005, 0.05 if quick else 0.095,
                                             {"solver": {"tick_work": 24}}),
             "carotid_advance_twist_work24": ("carotid", 0.005, None, {"solver": {"tick_work": 24}}),
             "carotid_advance_twist_closest_point": ("carotid", 0.005, None, {"contact": {"closest_point": True}}),
             "carotid_wire_catheter": ("carotid_wire_catheter", None, None, None)}
    metrics, samples, ok = {}, {}, True
    print(f"{'case':36} {'ticks':>6} {'conv':>6} {'relax':>6} {'median':>8} {'p90':>8} {'p99':>8} {'max':>8} "
          f"{'its':>5} {'RTF':>6}")
    for key, (scene, a, b, solver) in cases.items():
        if a is None:
            sim, t, its, conv, relaxing, sim_time, wall, tips = _coaxial(scene)
        else:
            sim, t, its, conv, relaxing, sim_time, wall, tips = _advance(scene, a, b, solver)
        ms = t * 1e3
        med, p90, p99 = np.median(ms), np.percentile(ms, 90), np.percentile(ms, 99)
        rtf = sim_time / wall
        print(f"{key:36} {len(t):6d} {int(conv.sum()):6d} {int(relaxing.sum()):6d} {med:7.2f}ms {p90:7.2f}ms "
              f"{p99:7.2f}ms {ms.max():7.1f}ms "
              f"{its.mean():5.2f} {rtf:6.2f}")
        hist, edges = np.histogram(ms, bins=[0, 2, 4, 6, 8, 10, 15, 20, 30, 50, 1e9])
        print(f"{'':36} distribution (ms): " + ", ".join(
            f"[{edges[i]:g},{edges[i + 1]:g}): {hist[i]}" for i in range(len(hist)) if hist[i]))
        metrics.update({f"{key}_ticks": len(t), f"{key}_converged": int(conv.sum()),
                        f"{key}_relaxing": int(relaxing.sum()),
                        f"{key}_median_ms": med, f"{key}_p90_ms": p90, f"{key}_p99_ms": p99,
                        f"{key}_max_ms": float(ms.max()), f"{key}_mean_iterations": float(its.mean()),
                        f"{key}_real_time_factor": rtf, f"{key}_strain_coordinates": sim.stepper.size,
                        f"{key}_contact_nodes": sim.scene.contact.nodes})
        samples[key] = {"t": (np.arange(1, len(t) + 1) * 0.01).tolist(), "tip": tips, "step_ms": ms.tolist()}
        if not key.endswith("_closest_point"):
            ok = ok and bool((conv | relaxing).all()) and med <= 10.0 and p99 <= 20.0
    return {"scenario": "realtime_step", "solver": "newton", "params": {"speed_m_s": 0.01, "rate_hz": 100},
            "sim_time_s": sum(len(s["t"]) for s in samples.values()) * 0.01,
            "steps": sum(len(s["t"]) for s in samples.values()),
            "samples": samples["catheter_curved_tube"], "all_samples": samples, "metrics": metrics, "passed": ok}
