# The default scene: the thesis catheter (§5.6.3 material) with a J tip, entering a synthetic left carotid
# bifurcation (common carotid 6.8 mm, internal 4.9 mm with a siphon-like loop, external 4.3 mm; sources
# in catheter_sim_ros/vessels.py, carotid_bifurcation). The vessel is the fitted blob set built by
#   python -m catheter_sim_ros.vessels build carotid_bifurcation -o config/vessels/carotid_bifurcation.blobs
# The fork is 45 mm ahead of the insertion point; the base rotation turns the J tip towards the internal
# (+y) at rotation 0 and towards the external carotid (-y) at rotation pi.
name: carotid
description: Thesis catheter with a J tip in a carotid bifurcation; choose the branch by rotating the base.
catheter:
  sections:
    - {length: 0.1, shape: circular, outer_radius: 2.8e-4, youngs_modulus: 300.0e6, poissons_ratio: 0.49, density: 1998.0}
  tip: {shape: j, radius: 0.008, angle: 0.8, plane_angle: 3.141592653589793}
model: {strains: kirchhoff, modes: 8}
vessel: {type: blobs, path: ../vessels/carotid_bifurcation.blobs}
# A hand pushes with at most 0.3 N (insertion.max_force: a 5 Fr J tip jammed head-on against the wall is
# held there, not driven into it); contact.stiffness follows the device's tip (1,000 N/m for the thesis
# catheter, scene.default_contact_stiffness).
insertion: {point: [0, 0, 0], direction: [1, 0, 0], up: [0, 1, 0], initial_length: 0.005, max_speed: 0.05, max_force: 0.3}
contact: {nodes: 50, activation: 0.65e7, friction: 0.0, slip_length: 1.0e-5, surface: catheter, grid: fixed, spacing: 2.0e-3, law: softplus}
solver: {name: newton, max_iterations: 12, tolerance: 1.0e-8}
