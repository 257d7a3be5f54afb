"""Contact queries against a large blob set (neighbour culling) and its truncation error."""
from __future__ import annotations

import time

import numpy as np

from catheter_sim_ros import surfaces


def _long_vessel(n_target: int = 2500) -> surfaces.BlobSurface:
    """A winding 3-D vessel of about n_target blobs (radius 1.5-3 mm, like cerebral/carotid)."""
    t = np.linspace(0.0, 1.0, 4000)
    pts = np.stack([0.25 * t + 0.02 * np.sin(9 * t), 0.03 * np.sin(7 * t), 0.03 * (1 - np.cos(5 * t))], axis=1)
    radii = 3e-3 - 1.5e-3 * t
    for scale in np.linspace(1.0, 20.0, 96):
        wall = surfaces.vessel_from_centerline(pts * scale, radii)
        if wall.n_blobs >= n_target:
            return wall
    return wall


def run(quick: bool = False) -> dict:
    """100 points near the wall of a ~2,500-blob vessel: zeta, gradient and Hessian per query."""
    wall = _long_vessel()
    rng = np.random.default_rng(0)
    reps = 50 if quick else 300
    times, queries = [], []
    centers = wall.centers
    for _ in range(reps):
        i = rng.integers(0, centers.shape[0] - 100)
        # 100 points along a stretch of the vessel, near and across its wall
        base = centers[i:i + 100]
        pts = base + rng.normal(size=base.shape) * 2e-3
        wall._cache_points = None                                     # a cold query every time
        t0 = time.perf_counter()
        s = wall.evaluate(pts, hessian=True)
        times.append(time.perf_counter() - t0)
        queries.append((pts, s.zeta))
    # the all-blob reference sums run after the timed loop: interleaved, their 15 MB temporaries
    # evicted the CPU caches before every query, which no solver does (it added ~0.5 ms per query)
    errs = [np.abs(z - wall.zeta_exact(p)).max() for p, z in queries]
    warm = []
    for _ in range(reps):                                             # the solver's case: small moves
        pts = pts + rng.normal(size=pts.shape) * 1e-5
        t0 = time.perf_counter()
        wall.evaluate(pts, hessian=True)
        warm.append(time.perf_counter() - t0)
    ms, warm_ms = np.array(times) * 1e3, np.array(warm) * 1e3
    err = float(np.max(errs))
    print(f"blobs {wall.n_blobs}, threshold S = {wall.threshold:.3e}, cut-off radius {wall.cutoff * 1e3:.2f} mm")
    print(f"100 points, zeta + gradient + Hessian: cold median {np.median(ms):.3f} ms "
          f"(p90 {np.percentile(ms, 90):.3f}),"
          f" warm (neighbour list reused) median {np.median(warm_ms):.3f} ms")
    print(f"truncation error: max |zeta_culled - zeta_all| = {err:.3e} = {err / wall.threshold:.2e} S "
          f"(tolerance {wall.truncation_tolerance:.0e} S, "
          f"{'guaranteed' if wall.truncation_guaranteed else 'assuming <= 64 culled blobs at the cut-off'})")
    return {"scenario": "contact_query", "solver": "blob culling",
            "params": {"blobs": wall.n_blobs, "points": 100, "truncation_tolerance": wall.truncation_tolerance},
            "sim_time_s": 0.0, "steps": reps, "samples": {"t": [], "tip": []},
            "metrics": {"blobs": wall.n_blobs, "cold_median_ms": float(np.median(ms)),
                        "cold_p90_ms": float(np.percentile(ms, 90)), "warm_median_ms": float(np.median(warm_ms)),
                        "truncation_error_over_S": err / wall.threshold,
                        "truncation_bound_over_S": wall.truncation_bound / wall.threshold},
            "passed": bool(np.median(ms) <= 1.0 and err <= 1e-3 * wall.threshold)}
