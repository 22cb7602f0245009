# An obstacle field: crates on both sides of a fence across the hall, and one 0.6 m gap in the fence,
# barely wider than the 0.5 m robot (0.05 m to spare each side, far less than the 0.314 m safety
# margin). The hall is closed, so the gap is the only way through: the trajectory follows its
# medial axis there, and the on-line planner must creep through it. Landmarks are crate and fence
# corners and wall faces.
name: gap_field
robot:
  half_width: 0.25
  wheelbase: 0.5
  max_steering_deg: 30
  s_max: 1.0
  cycle_time: 3.0
camera:
  focal_length_px: 400
  baseline: 0.3
  image_width: 640
  image_height: 480
  height: 1.0
  pan_limit_deg: 90
noise:
  sigma_s: 0.1
  sigma_steering_deg: 3
  sigma_pan_deg: 0
  sigma_pixel: 1
  truncate_sigma: 3
start: {x: 0.7, y: 1.5, theta_deg: 0}
goal: {x: 9, y: 3}
obstacles:
  # south wall (face at y = 0)
  - [[-0.5, -0.3], [10, -0.3], [10, 0], [-0.5, 0]]
  # north wall (face at y = 5)
  - [[-0.5, 5], [10, 5], [10, 5.3], [-0.5, 5.3]]
  # fence, south part (up to y = 2.2)
  - [[4.6, 0], [5, 0], [5, 2.2], [4.6, 2.2]]
  # fence, north part (from y = 2.8): a 0.6 m gap for a 0.5 m wide robot
  - [[4.6, 2.8], [5, 2.8], [5, 5], [4.6, 5]]
  # crate
  - [[1.8, 2.6], [2.6, 2.6], [2.6, 3.4], [1.8, 3.4]]
  # crate
  - [[2.8, 0.9], [3.4, 0.9], [3.4, 1.5], [2.8, 1.5]]
  # crate
  - [[6.6, 3.2], [7.2, 3.2], [7.2, 3.8], [6.6, 3.8]]
  # crate
  - [[7, 0.8], [7.8, 0.8], [7.8, 1.6], [7, 1.6]]
  # west wall, closing the hall
  - [[-0.8, -0.3], [-0.5, -0.3], [-0.5, 5.3], [-0.8, 5.3]]
  # east wall, closing the hall
  - [[10, -0.3], [10.3, -0.3], [10.3, 5.3], [10, 5.3]]
landmarks:
  - {id: 1, x: 1, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 2.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 4, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 1, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 2.5, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 4, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 1.8, y: 2.6, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 2.6, y: 2.6, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 2.6, y: 3.4, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 2.8, y: 1.5, z_min: 0.2, z_max: 1.8}
  - {id: 11, x: 3.4, y: 1.5, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 3.4, y: 0.9, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 4.6, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 4.6, y: 2.8, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 5, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 5, y: 2.8, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 4.6, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 4.6, y: 3.8, z_min: 0.2, z_max: 1.8}
  - {id: 19, x: 5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 20, x: 5, y: 3.8, z_min: 0.2, z_max: 1.8}
  - {id: 21, x: 6.6, y: 3.2, z_min: 0.2, z_max: 1.8}
  - {id: 22, x: 7.2, y: 3.2, z_min: 0.2, z_max: 1.8}
  - {id: 23, x: 7, y: 1.6, z_min: 0.2, z_max: 1.8}
  - {id: 24, x: 7.8, y: 1.6, z_min: 0.2, z_max: 1.8}
  - {id: 25, x: 6, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 26, x: 8, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 27, x: 6, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 28, x: 8, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 29, x: 9.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 30, x: 9.5, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 31, x: 10, y: 2.5, z_min: 0.2, z_max: 1.8}
  - {id: 32, x: -0.5, y: 2.5, z_min: 0.2, z_max: 1.8}
