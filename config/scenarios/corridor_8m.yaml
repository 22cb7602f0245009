# The paper's simulation of section 3.2.3: an 8 m straight target trajectory, s_max = 1 m,
# sigma_s^2 = 0.1^2 * s / s_max, sigma_lambda = 3 deg, sigma_psi = 0, sigma_pixel = 1 px.
# Walls 1.4 m apart: the robot's reference point has 0.45 m to either obstacle region, not much
# more than the 0.314 m 3-sigma lateral deviation of one s_max step (the safety margin): a well
# localised robot takes full s_max steps, but uncertainty accumulated over a step or two without a
# good observation shortens them. Landmarks are vertical edges on the wall faces (y = +-0.7),
# alternating sides every 0.5 m, and the two wall ends past the goal.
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
start: {x: 0, y: 0, theta_deg: 0}
goal: {x: 8, y: 0}
obstacles:
  # left wall, face at y = 0.7
  - [[-1, 0.7], [10, 0.7], [10, 1], [-1, 1]]
  # right wall, face at y = -0.7
  - [[-1, -1], [10, -1], [10, -0.7], [-1, -0.7]]
landmarks:
  - {id: 1, x: 0.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 1, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 1.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 2, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 2.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 3, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 3.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 4, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 4.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 5, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 11, x: 5.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 6, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 6.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 7, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 7.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 8, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 8.5, y: 0.7, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 9, y: -0.7, z_min: 0.2, z_max: 1.8}
  - {id: 19, x: 9.5, y: 0.7, z_min: 0.2, z_max: 1.8}
