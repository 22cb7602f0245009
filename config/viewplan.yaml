# One parameter file for every node (`--ros-args --params-file config/viewplan.yaml`).
# Each node reads its own section; the scenario file is passed separately (parameter `scenario`).
# Every parameter is declared with a range in its node (PARAMS) and listed in docs/parameters.md.
/**/base_sim:
  ros__parameters:
    use_sim_time: false       # base_sim owns simulated time and publishes /clock (true refused)
    rate_factor: 20.0         # simulated seconds per real second [0.01, 1000]
    publish_rate: 100.0       # real-time ticks per second: /clock, ground_truth, odom, joint_states
    seed: 0                   # control-noise generator (Eq. 4)
    start_time: 0.0           # simulated time at start-up [s]
    trigger_delay: 0.1        # real s after the awaited nodes are ready, before the start-up viewpoint
    await_planner: true       # start-up viewpoint waits for a command publisher + trigger subscriber
    collision_step: 0.02      # m of arc between collision checks (entry point then bisected)
    goal_tolerance: 0.5       # m, true distance counted as reached: the planner stops within 0.4 m of
                              # its estimate, plus the estimate error
    diagnostic_period: 1.0    # real s between periodic diagnostics (events publish at once)

/**/stereo_camera_sim:
  ros__parameters:
    use_sim_time: true        # stamps come from the trigger; the clock is only for diagnostics
    seed: 1                   # pixel-noise generator
    noise_sigma: -1.0         # grey levels; negative: the scenario's noise.sigma_pixel
    wall_height: 2.5          # m, height of every obstacle face
    pole_radius: 0.02         # m, a landmark in free space is drawn as a pole
    frame_id: stereo_camera_optical

/**/segment_detector:
  ros__parameters:
    use_sim_time: true
    pan_joint: pan               # joint_states name of the head's pan joint ('' = fixed head)
    sigma_pan_deg: 0.0           # std of the pan reading (the paper's sigma_psi = 0)
    sigma_pixel: -1.0            # Eq. (6) pixel error [px]; negative = the scenario's
    pose_stamp_tolerance: 0.75   # |pose stamp - capture stamp| accepted [s] (T/4)
    pan_stamp_tolerance: 0.5     # gap to a pan reading at the capture [s]
    pose_wait: 2.0               # wall time a pair waits for its prediction [s]
    pair_timeout: 2.0            # wall time an image waits for its partner [s]
    region_sigma: 3.0            # search region half width [sigma] (Eq. 14)
    edge_threshold: 20.0         # smallest edge contrast [grey levels]
    min_length: 12               # shortest vertical segment [px]
    max_gap: 8                   # rows a segment may miss [px]
    max_slope: 0.1               # largest |du/dv| of a vertical segment
    row_step: 2                  # examine every 2nd row (derivatives at full resolution)
    min_similarity: 0.85         # stereo similarity (overlap, orientation, length) threshold
    gate_chi2: 11.829            # candidate gate, chi-square 2 dof at 3 sigma
    pair_gate_chi2: 14.156       # implied-pose gate, chi-square 3 dof at 3 sigma
    extent_tolerance_px: 4.0     # segment ends vs the landmark's z range [px]
    min_coverage: 0.6            # fraction of the landmark length a segment must cover
    check_occlusion: true        # skip / do not report landmarks obstacles may hide
    max_range: 8.0               # landmarks farther than this are not reported [m]
    corner_margin_deg: 8.0       # corners seen near edge-on / by one camera: not reported
    diagnostics_period: 1.0      # wall time between diagnostics [s]

/**/localizer:
  ros__parameters:
    use_sim_time: true
    stamp_tolerance: 0.75     # s, detection/capture and capture/prediction matching (T/4)

/**/planner:
  ros__parameters:
    use_sim_time: true
    stamp_tolerance: 0.75     # s, the localizer's: poses within T - 2x this are one viewpoint

# Only started by `viewplan-bringup --faults SPEC` (which sets these from SPEC): seeded faults
# between the detector (remapped to detections_raw) and the localizer. Default: no fault.
/**/fault_relay:
  ros__parameters:
    use_sim_time: true        # delays count simulated cycles
    drop: 0.0                 # probability a detection batch is dropped
    delay: 0                  # longest delay [cycles]; 0: none
    delay_prob: 0.3           # probability a batch is delayed (when delay >= 1)
    dup: 0.0                  # probability a batch is sent twice
    reorder: 0.0              # probability a batch is swapped with the next one
    nan: 0.0                  # probability one field of one point is NaN
    seed: 0                   # fault generator
    diagnostics_period: 1.0   # wall s between diagnostics (also after every batch sent)
