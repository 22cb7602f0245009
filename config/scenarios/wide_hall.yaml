# A wide, bare hall, 14 m x 10 m, crossed from west to east 4 m from its south wall and 6 m from
# its north wall. Few landmarks and none ahead: panels every 2.5 m on the south wall (4 m to the
# right of the route), three on the north wall (6 m to the left) and the two far corners. So the
# head must pan far to the side, about 90 deg (the pan limit) for the landmarks abeam, to see
# anything, at ranges of 4-7 m where a stereo fix is poor (a depth sigma of decimetres). No
# obstacle is near the route, so no step is unsafe: the test is whether the estimate stays good
# enough to stop at the goal with the true pose inside the goal tolerance.
name: wide_hall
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
start: {x: 1.5, y: 4, theta_deg: 0}
goal: {x: 12.5, y: 4}
obstacles:
  # south wall (face at y = 0)
  - [[-0.3, -0.3], [14.3, -0.3], [14.3, 0], [-0.3, 0]]
  # north wall (face at y = 10)
  - [[-0.3, 10], [14.3, 10], [14.3, 10.3], [-0.3, 10.3]]
  # west wall (face at x = 0)
  - [[-0.3, 0], [0, 0], [0, 10], [-0.3, 10]]
  # east wall (face at x = 14)
  - [[14, 0], [14.3, 0], [14.3, 10], [14, 10]]
landmarks:
  # south wall face, every 2.5 m
  - {id: 1, x: 1, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 3.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 6, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 8.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 11, y: 0, z_min: 0.2, z_max: 1.8}
  # north wall face
  - {id: 6, x: 3.5, y: 10, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 7, y: 10, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 10.5, y: 10, z_min: 0.2, z_max: 1.8}
  # the far corners (south-east, north-east)
  - {id: 9, x: 14, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 14, y: 10, z_min: 0.2, z_max: 1.8}
