# The thesis catheter (§5.6.3 material: E = 300 MPa, nu = 0.49, radius 0.28 mm, 1998 kg/m^3) advanced
# through a curved tube (radius 2 mm, 90 degree bend of radius 20 mm), the default real-time scene.
name: catheter_tube
description: Thesis catheter (0.1 m) in a curved 2 mm-radius vessel; Kirchhoff rod for real-time use.
catheter:
  sections:
    - {length: 0.1, shape: circular, outer_radius: 2.8e-4, youngs_modulus: 300.0e6, poissons_ratio: 0.49, density: 1998.0}
model: {strains: kirchhoff, modes: 8}
vessel: {type: curved_tube, radius: 2.0e-3, bend_radius: 0.02, bend_angle: 1.5707963267948966, lead_in: 0.02, lead_out: 0.06}
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 0, 1], initial_length: 0.005, max_speed: 0.05}
contact: {nodes: 50, stiffness: 1000.0, activation: 0.65e7, friction: 0.0, slip_length: 1.0e-5, law: softplus}
solver: {name: newton, max_iterations: 12, tolerance: 1.0e-8}
