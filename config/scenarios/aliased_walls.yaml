# Aliasing: an L-shaped corridor, 2.4 m wide, lined on both long walls with identical landmark
# panels every 1.5 m, the same x (or y) on both sides. Every edge looks like its neighbours, so
# a pose error of one spacing (1.5 m along the corridor) explains an image almost as well as the
# truth, and far down the corridor neighbouring edges lie a few pixels apart: association must
# rest on the predicted pose, not on appearance. The robot starts at the closed west end, drives
# 11 m east, turns left into the north leg and stops near its closed end: 15.7 m in all. The
# corridor is wide enough that no narrow space arises (faces 2.4 m apart: 1.9 m free for the
# reference point), so only perception limits the steps.
name: aliased_walls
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
start: {x: 0.5, y: 0, theta_deg: 0}
goal: {x: 12.8, y: 4.8}
obstacles:
  # outer wall: the south side of the east leg (face at y = -1.2) and the east side of the north
  # leg (face at x = 14)
  - [[-0.8, -1.5], [14.3, -1.5], [14.3, 6.5], [14, 6.5], [14, -1.2], [-0.8, -1.2]]
  # inner wall: the north side of the east leg (face at y = 1.2) and the west side of the north
  # leg (face at x = 11.6), with the inner corner at (11.6, 1.2)
  - [[-0.8, 1.2], [11.6, 1.2], [11.6, 6.5], [11.3, 6.5], [11.3, 1.5], [-0.8, 1.5]]
  # west end wall behind the start (face at x = -0.5)
  - [[-0.8, -1.2], [-0.5, -1.2], [-0.5, 1.2], [-0.8, 1.2]]
  # north end wall (face at y = 6.2)
  - [[11.6, 6.2], [14, 6.2], [14, 6.5], [11.6, 6.5]]
landmarks:
  # east leg, south face (y = -1.2), every 1.5 m
  - {id: 1, x: 0.5, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 2, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 3.5, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 5, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 6.5, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 8, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 9.5, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 11, y: -1.2, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 12.5, y: -1.2, z_min: 0.2, z_max: 1.8}
  # east leg, north face (y = 1.2), the same x
  - {id: 11, x: 0.5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 2, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 3.5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 6.5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 8, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 9.5, y: 1.2, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 11, y: 1.2, z_min: 0.2, z_max: 1.8}
  # north leg, east face (x = 14), every 1.5 m
  - {id: 21, x: 14, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 22, x: 14, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 23, x: 14, y: 3.5, z_min: 0.2, z_max: 1.8}
  - {id: 24, x: 14, y: 5, z_min: 0.2, z_max: 1.8}
  # north leg, west face (x = 11.6), the same y
  - {id: 32, x: 11.6, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 33, x: 11.6, y: 3.5, z_min: 0.2, z_max: 1.8}
  - {id: 34, x: 11.6, y: 5, z_min: 0.2, z_max: 1.8}
