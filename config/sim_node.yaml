# sim_node parameters (the defaults). Use with
#   sim_node --ros-args --params-file config/sim_node.yaml
# Ranges: `ros2 param describe /catheter_sim <name>` or the README's parameter table.
/catheter_sim:
  ros__parameters:
    scene: carotid                # built-in scene name or scene YAML path
    solver: ""                    # newton | bdf | radau | rk45; empty keeps the scene's solver
    rate: 100.0                   # Hz, ticks and state messages per second
    world_frame: world
    cmd_timeout: 0.5              # s without cmd_vel before the speeds are zeroed
    max_insertion_speed: 0.02     # m/s
    max_rotation_speed: 3.141592653589793   # rad/s
    output_points: 50             # frames in ~/poses
    marker_decimation: 1          # ~/markers every N-th tick
    marker_force_scale: 0.2       # m of arrow per N of contact force
    vessel_mesh_samples: 100000   # grid samples of the vessel mesh
    log_path: ""                  # run-log directory to create; empty: no log
    start_paused: false
    realtime: true                # false: as fast as possible, publishing /clock
    publish_stiffness: true       # ~/base_stiffness/* while someone subscribes (haptic_bridge)
    fluoroscopy_rate: 0.0         # Hz of ~/fluoroscopy images; 0: off
    fluoroscopy_size: 256         # px, rows and columns
    fluoroscopy_primary_angle: 0.0    # rad, C-arm swing from the face-on view
    fluoroscopy_secondary_angle: 0.0  # rad, C-arm tilt
    target: ""                    # ~/skill_metrics target: a vessel branch (ICA, ECA, ...) or "x,y,z"; empty: none
