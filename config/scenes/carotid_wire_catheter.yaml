# Coaxial instruments in the carotid bifurcation of the default scene: a J-tipped 5 Fr diagnostic catheter
# (devices.py, diagnostic_5fr) over a 0.035 in guidewire (guidewire_0035), each pushed and turned from its own
# hub. The wire starts parked inside the catheter with its tip 10 mm behind the catheter's; advanced past the
# J it straightens it (the bundle's stiffness-weighted rest curvature), pulled back the J recovers.
# Command the wire with Simulation.command(..., instrument="guidewire") or the node's ~/guidewire/cmd_vel.
name: carotid_wire_catheter
description: J-tipped 5 Fr catheter over a 0.035 in guidewire in a carotid bifurcation; each device pushed and turned on its own.
instruments:
  - {name: catheter, preset: diagnostic_5fr, length: 1.0, initial_length: 0.015,
     tip: {shape: j, radius: 0.008, angle: 0.8, plane_angle: 3.141592653589793}}
  - {name: guidewire, preset: guidewire_0035, length: 1.5, initial_length: 0.005}
model: {strains: kirchhoff, modes: 8}
vessel: {type: blobs, path: ../vessels/carotid_bifurcation.blobs}
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 1, 0], initial_length: 0.015, max_speed: 0.05}
contact: {nodes: 50, stiffness: 1000.0, activation: 0.65e7, friction: 0.0, slip_length: 1.0e-5, surface: catheter, grid: fixed, spacing: 2.0e-3, law: softplus}
solver: {name: newton, max_iterations: 12, tolerance: 1.0e-8}
