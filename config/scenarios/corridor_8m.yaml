# The paper's simulation of section 3.2.3: an 8 m straight target trajectory, s_max = 1 m,
# sigma_s^2 = 0.1^2 * s / s_max, sigma_lambda = 3 deg, sigma_psi = 0, sigma_pixel = 1 px, inside a
# corridor narrow enough that the uncertainty matters, with landmarks on both walls.
name: corridor_8m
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
start: {x: 0.0, y: 0.0, theta_deg: 0}
goal: {x: 8.0, y: 0.0}
obstacles:
  - [[-1.0, 0.9], [9.0, 0.9], [9.0, 1.2], [-1.0, 1.2]]
  - [[-1.0, -1.2], [9.0, -1.2], [9.0, -0.9], [-1.0, -0.9]]
landmarks:
  - {id: 1, x: 1.0, y: 0.9, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 2.5, y: -0.9, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 3.5, y: 0.9, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 5.0, y: -0.9, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 6.0, y: 0.9, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 7.5, y: -0.9, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 8.5, y: 0.9, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 9.0, y: 0.0, z_min: 0.2, z_max: 1.8}
