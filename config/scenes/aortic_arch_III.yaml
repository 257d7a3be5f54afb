# Aortic arch type III with brachiocephalic trunk, left common carotid and left subclavian (sources in
# catheter_sim_ros/vessels.py, aortic_arch), the fitted blob set built by
#   python -m catheter_sim_ros.vessels build aortic_arch --arch-type III -o config/vessels/aortic_arch_III.blobs
# A catheter climbing the descending aorta from the origin along +z (femoral access). The device is the
# thesis catheter material over 0.25 m: geometry only, no arch navigation has been validated with it.
name: aortic_arch_III
description: Type III aortic arch with its three great vessels; femoral approach up the descending aorta.
catheter:
  sections:
    - {length: 0.25, shape: circular, outer_radius: 2.8e-4, youngs_modulus: 300.0e6, poissons_ratio: 0.49, density: 1998.0}
  tip: {shape: j, radius: 0.01, angle: 1.0}
model: {strains: kirchhoff, modes: 10}
vessel: {type: blobs, path: ../vessels/aortic_arch_III.blobs}
# A hand pushes with at most 0.3 N (insertion.max_force: a 5 Fr J tip jammed head-on against the wall is
# held there, not driven into it); contact.stiffness follows the device's tip (1,000 N/m for the thesis
# catheter, scene.default_contact_stiffness).
insertion: {point: [0, 0, 0], direction: [0, 0, 1], up: [1, 0, 0], initial_length: 0.005, max_speed: 0.05, max_force: 0.3}
contact: {nodes: 60, activation: 0.65e7, friction: 0.0, slip_length: 1.0e-5, surface: catheter, grid: fixed, spacing: 2.0e-3, law: softplus}
solver: {name: newton, max_iterations: 12, tolerance: 1.0e-8}
