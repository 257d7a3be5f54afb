# Thesis §3.5.2: the cantilever beam, by dynamic Chebyshev collocation (ch. 3). A straight steel rod clamped at
# the origin, at rest, under a tip force of -10 N (z) from t = 0 (bench ch3_cantilever has the comparisons).
# The clamp does not move: commands are refused (the free-free solver with a proximal hand is ch. 4).
name: cantilever
description: Steel rod (l = 1 m, square 10 mm) clamped at the origin under a -10 N tip force from rest.
catheter:
  sections:
    - {length: 1.0, shape: square, side: 0.01, youngs_modulus: 210.0e9, poissons_ratio: 0.2, density: 7800.0}
model: {strains: cosserat, modes: 8}
vessel: {type: none}
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 0, 1], initial_length: 1.0, max_speed: 0.1}
loads: {tip_force: [0, 0, -10.0]}
solver: {name: collocation, mode: dynamic, points: 30, time_step: 0.002, start: rest}
