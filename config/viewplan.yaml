# One parameter file for every node (`--ros-args --params-file config/viewplan.yaml`).
# Each node reads its own section; the scenario file is passed separately (parameter `scenario`).
# Every parameter is documented in the README ("Parameters") and declared with a range.
base_sim:
  ros__parameters:
    use_sim_time: false

stereo_camera_sim:
  ros__parameters:
    use_sim_time: true

segment_detector:
  ros__parameters:
    use_sim_time: true

localizer:
  ros__parameters:
    use_sim_time: true

planner:
  ros__parameters:
    use_sim_time: true
