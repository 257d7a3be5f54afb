# Thesis §3.5.2: a rod bent by a -5 N tip force (z), then released at t = 0, by the dynamic Lagrangian model
# ((2.27), 8 Legendre modes per strain). For the collocation run use
# solver: {name: collocation, mode: dynamic, points: 30, time_step: 2.5e-4, start: static, release_at: 0}
# (the default Lobatto nodes; the thesis' nodes, nodes: roots, need points: 100; bench ch3_bent_release
# compares all of them).
name: bent_release
description: Steel-like rod (l = 0.4 m, square 2 mm) bent by a tip force, released at t = 0, clamped at the origin.
catheter:
  sections:
    - {length: 0.4, shape: square, side: 0.002, youngs_modulus: 207.0e8, poissons_ratio: 0.2, density: 8000.0}
model: {strains: cosserat, modes: 8, max_segment_length: 0.005}
vessel: {type: none}
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 0, 1], initial_length: 0.4, max_speed: 0.1}
loads: {tip_force: [0, 0, -5.0]}
solver: {name: lagrangian_dynamic, time_step: 2.5e-4, start: static, release_at: 0.0}
