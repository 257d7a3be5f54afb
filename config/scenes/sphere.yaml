# Thesis §5.6.1: a steel rod pushed into and pulled back from the inside of a sphere.
name: sphere
description: Steel rod (l = 0.5 m) inside a one-blob sphere of radius 0.75 m; base on x at height R_s/2.
catheter:
  sections:
    - {length: 0.5, shape: circular, outer_radius: 1.0e-3, youngs_modulus: 200.0e9, shear_modulus: 80.0e9, density: 7850.0}
model: {strains: cosserat, modes: 8}
vessel: {type: sphere, center: [0, 0, 0], radius: 0.75}
insertion: {point: [0, 0, 0.375], direction: [1, 0, 0], up: [0, 0, 1], initial_length: 0.5, max_speed: 2.0}
contact: {nodes: 100, stiffness: 1.0e4, activation: 0.5e6}
solver: {name: newton, damping: 0.01}
