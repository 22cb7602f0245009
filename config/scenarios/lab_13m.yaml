# A laboratory like the paper's Fig. 11: about 13 m of lines and arcs from a wide room (A) through a
# 3 m narrow corridor (faces 1.0 m apart, so the enlarged regions overlap: narrow space) into a
# second wide room (B), turning left towards the goal. The walls of each side are drawn so that
# the north and south sides stay distinct obstacles (doors in the west wall, an opening in B's
# north-east corner). Landmarks are wall corners and points on wall faces along the route.
name: lab_13m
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
start: {x: 0.7, y: -1.3, theta_deg: 0}
goal: {x: 11, y: 4}
obstacles:
  # room A, north wall
  - [[0, 2], [5, 2], [5, 2.3], [0, 2.3]]
  # room A, south wall
  - [[0, -2.3], [5, -2.3], [5, -2], [0, -2]]
  # room A, west wall north of the door
  - [[-0.3, 0.6], [0, 0.6], [0, 2.3], [-0.3, 2.3]]
  # room A, west wall south of the door
  - [[-0.3, -2.3], [0, -2.3], [0, -0.6], [-0.3, -0.6]]
  # corridor block, north, face at y = 0.5
  - [[5, 0.5], [8, 0.5], [8, 2.3], [5, 2.3]]
  # corridor block, south, face at y = -0.5
  - [[5, -2.3], [8, -2.3], [8, -0.5], [5, -0.5]]
  # room B, west wall
  - [[7.7, 2.3], [8, 2.3], [8, 5.3], [7.7, 5.3]]
  # room B, north wall (open to the east of x = 11)
  - [[8, 5], [11, 5], [11, 5.3], [8, 5.3]]
  # room B, south wall
  - [[8, -2.3], [12.3, -2.3], [12.3, -2], [8, -2]]
  # room B, east wall
  - [[12, -2], [12.3, -2], [12.3, 3.8], [12, 3.8]]
  # room A, cabinet
  - [[2.2, 0.5], [3, 0.5], [3, 1.1], [2.2, 1.1]]
landmarks:
  - {id: 1, x: 1, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 2, y: -2, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 2.2, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 3, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 2.2, y: 1.1, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 3, y: 1.1, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 3, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 4, y: -2, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 4.5, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 5, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 11, x: 5, y: -0.5, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 5.75, y: -0.5, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 6.25, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 6.75, y: -0.5, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 7.25, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 8, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 8, y: -0.5, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 8, y: 1.8, z_min: 0.2, z_max: 1.8}
  - {id: 19, x: 8, y: 3, z_min: 0.2, z_max: 1.8}
  - {id: 20, x: 8, y: 4.2, z_min: 0.2, z_max: 1.8}
  - {id: 21, x: 9, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 22, x: 10, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 23, x: 11, y: 5, z_min: 0.2, z_max: 1.8}
  - {id: 24, x: 12, y: -1, z_min: 0.2, z_max: 1.8}
  - {id: 25, x: 12, y: 0.5, z_min: 0.2, z_max: 1.8}
  - {id: 26, x: 12, y: 2, z_min: 0.2, z_max: 1.8}
  - {id: 27, x: 12, y: 3.5, z_min: 0.2, z_max: 1.8}
  - {id: 28, x: 9.5, y: -2, z_min: 0.2, z_max: 1.8}
  - {id: 29, x: 11, y: -2, z_min: 0.2, z_max: 1.8}
