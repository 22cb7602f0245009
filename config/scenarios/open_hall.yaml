# A long open hall, 6 m wide, with three pillars: no narrow space anywhere, so the trajectory is the
# shortest curvature-bounded path around the pillars' enlarged regions and the on-line planner
# can take s_max steps most of the way. Landmarks every 2 m on both walls and on the pillars.
name: open_hall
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
start: {x: 0.5, y: 3, theta_deg: 0}
goal: {x: 20, y: 3}
obstacles:
  # south wall (face at y = 0)
  - [[-0.5, -0.3], [21, -0.3], [21, 0], [-0.5, 0]]
  # north wall (face at y = 6)
  - [[-0.5, 6], [21, 6], [21, 6.3], [-0.5, 6.3]]
  # pillar
  - [[4, 2.5], [4.6, 2.5], [4.6, 3.1], [4, 3.1]]
  # pillar
  - [[9, 3.6], [9.6, 3.6], [9.6, 4.2], [9, 4.2]]
  # pillar
  - [[14, 1.6], [14.6, 1.6], [14.6, 2.2], [14, 2.2]]
landmarks:
  - {id: 1, x: 1, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 3, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 7, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 9, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 11, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 13, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 15, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 17, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 19, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 11, x: 2, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 4, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 6, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 8, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 10, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 12, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 14, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 16, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 19, x: 18, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 20, x: 20, y: 6, z_min: 0.2, z_max: 1.8}
  - {id: 21, x: 4, y: 2.5, z_min: 0.2, z_max: 1.8}
  - {id: 22, x: 4.6, y: 3.1, z_min: 0.2, z_max: 1.8}
  - {id: 23, x: 9, y: 3.6, z_min: 0.2, z_max: 1.8}
  - {id: 24, x: 9.6, y: 4.2, z_min: 0.2, z_max: 1.8}
  - {id: 25, x: 14, y: 1.6, z_min: 0.2, z_max: 1.8}
  - {id: 26, x: 14.6, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 27, x: 4.6, y: 2.5, z_min: 0.2, z_max: 1.8}
  - {id: 28, x: 9.6, y: 3.6, z_min: 0.2, z_max: 1.8}
  - {id: 29, x: 14.6, y: 1.6, z_min: 0.2, z_max: 1.8}
