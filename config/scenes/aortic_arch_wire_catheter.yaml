# Coaxial navigation into a great vessel, femoral approach up the descending aorta of the type II arch of
# aortic_arch_II (sources in catheter_sim_ros/vessels.py, aortic_arch): a straight 5 Fr diagnostic catheter
# (devices.py, diagnostic_5fr) over a 0.035 in guidewire (guidewire_0035) with an angled tip (6 mm radius,
# 1 rad; our choice, like an angled hydrophilic wire). Advanced alone, the straight catheter slides along the
# roof of the arch past the left subclavian ostium into the left common carotid; the wire turned by -0.8 rad
# hooks the left subclavian, and the catheter follows over it (test_coaxial, python -m bench run arch_navigation).
name: aortic_arch_wire_catheter
description: Straight 5 Fr catheter over an angled 0.035 in wire in a type II arch; wire first to enter the left subclavian.
instruments:
  - {name: catheter, preset: diagnostic_5fr, length: 1.0, initial_length: 0.01}
  - {name: guidewire, preset: guidewire_0035, length: 1.5, initial_length: 0.005,
     tip: {shape: j, radius: 0.006, angle: 1.0}}
model: {strains: kirchhoff, modes: 10, max_segment_length: 5.0e-3}
vessel: {type: blobs, path: ../vessels/aortic_arch_II.blobs}
insertion: {point: [0, 0, 0], direction: [0, 0, 1], up: [1, 0, 0], initial_length: 0.01, max_speed: 0.05}
contact: {nodes: 60, stiffness: 1000.0, activation: 0.65e7, friction: 0.0, slip_length: 1.0e-5, surface: catheter, grid: fixed, spacing: 2.0e-3, law: softplus}
solver: {name: newton, max_iterations: 12, tolerance: 1.0e-8}
