# Thesis §5.6.2: a rubber rod inserted into, then removed from, a helical tube.
name: helix_tube
description: Rubber rod (l = 0.7 m) in the thesis helical tube (tube radius 0.016 m, helix radius 0.03 m).
catheter:
  sections:
    - {length: 0.7, shape: circular, outer_radius: 5.0e-3, youngs_modulus: 5.0e6, poissons_ratio: 0.5, density: 1100.0}
model: {strains: cosserat, modes: 8}
vessel: {type: helix_tube, tube_radius: 0.016, blob_width: 2.0e-3, threshold: 2.0e-5, helix_radius: 0.03, pitch: 0.25}
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 0, 1], initial_length: 0.01, max_speed: 0.05}
contact: {nodes: 100, stiffness: 1000.0, activation: 0.7e7, friction: 0.0, slip_length: 1.0e-4}
solver: {name: newton, damping: 3.0, max_iterations: 12, tolerance: 1.0e-8}
