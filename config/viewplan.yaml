# One parameter file for every node (`--ros-args --params-file config/viewplan.yaml`).
# Each node reads its own section; the scenario file is passed separately (parameter `scenario`).
# Every parameter is documented in the README ("Parameters") and declared with a range.
base_sim:
  ros__parameters:
    use_sim_time: false       # base_sim owns simulated time and publishes /clock (true refused)
    rate_factor: 20.0         # simulated seconds per real second [0.01, 1000]
    publish_rate: 100.0       # real-time ticks per second: /clock, ground_truth, odom, joint_states
    seed: 0                   # control-noise generator (Eq. 4)
    start_time: 0.0           # simulated time at start-up [s]
    trigger_delay: 1.0        # real s before the start-up viewpoint is triggered (DDS discovery)
    await_planner: true       # start-up viewpoint waits for a command publisher + trigger subscriber
    collision_step: 0.02      # m of arc between collision checks (entry point then bisected)
    goal_tolerance: 0.3       # m, true distance from the goal that counts as reached
    diagnostic_period: 1.0    # real s between periodic diagnostics (events publish at once)

stereo_camera_sim:
  ros__parameters:
    use_sim_time: true        # stamps come from the trigger; the clock is only for diagnostics
    seed: 1                   # pixel-noise generator
    noise_sigma: -1.0         # grey levels; negative: the scenario's noise.sigma_pixel
    wall_height: 2.5          # m, height of every obstacle face
    pole_radius: 0.02         # m, a landmark in free space is drawn as a pole
    frame_id: stereo_camera_optical

segment_detector:
  ros__parameters:
    use_sim_time: true

localizer:
  ros__parameters:
    use_sim_time: true

planner:
  ros__parameters:
    use_sim_time: true
