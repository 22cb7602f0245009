# A turn through a doorway: from room 1 the robot heads for a 1.0 m door at the north end of the
# dividing wall at x = 6 (the enlarged regions of the two door posts overlap: a short narrow
# space), passes it and turns right around the door post towards the goal in room 2. The south
# wall and the lower door post are one obstacle, the north wall and the upper post another.
# Landmarks are door posts, wall faces and the workbench's corners.
name: doorway_turn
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
start: {x: 1, y: 1, theta_deg: 0}
goal: {x: 7.6, y: 0.9}
obstacles:
  # south wall (face at y = 0), joined to the lower door post
  - [[-0.3, -0.3], [11, -0.3], [11, 0], [-0.3, 0]]
  # west wall, leaving a 1.5 m opening at the north-west corner
  - [[-0.3, 0], [0, 0], [0, 2.5], [-0.3, 2.5]]
  # north wall (face at y = 4.5), joined to the upper door post
  - [[1.5, 4.5], [11, 4.5], [11, 4.8], [1.5, 4.8]]
  # dividing wall south of the door (door post at y = 3.2)
  - [[5.85, 0], [6.15, 0], [6.15, 3.2], [5.85, 3.2]]
  # dividing wall north of the door (door post at y = 4.2)
  - [[5.85, 4.2], [6.15, 4.2], [6.15, 4.5], [5.85, 4.5]]
  # room 2, workbench
  - [[9.6, 2.2], [11, 2.2], [11, 3.4], [9.6, 3.4]]
landmarks:
  - {id: 1, x: 1.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 2, x: 3, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 3, x: 4.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 4, x: 2.5, y: 4.5, z_min: 0.2, z_max: 1.8}
  - {id: 5, x: 4, y: 4.5, z_min: 0.2, z_max: 1.8}
  - {id: 6, x: 5.85, y: 1, z_min: 0.2, z_max: 1.8}
  - {id: 7, x: 5.85, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 8, x: 5.85, y: 3.2, z_min: 0.2, z_max: 1.8}
  - {id: 9, x: 5.85, y: 4.2, z_min: 0.2, z_max: 1.8}
  - {id: 10, x: 6.15, y: 3.2, z_min: 0.2, z_max: 1.8}
  - {id: 11, x: 6.15, y: 4.2, z_min: 0.2, z_max: 1.8}
  - {id: 12, x: 6.15, y: 1, z_min: 0.2, z_max: 1.8}
  - {id: 13, x: 6.15, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 14, x: 7, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 15, x: 8.5, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 16, x: 10, y: 0, z_min: 0.2, z_max: 1.8}
  - {id: 17, x: 7, y: 4.5, z_min: 0.2, z_max: 1.8}
  - {id: 18, x: 8.5, y: 4.5, z_min: 0.2, z_max: 1.8}
  - {id: 19, x: 9.6, y: 2.2, z_min: 0.2, z_max: 1.8}
  - {id: 20, x: 9.6, y: 3.4, z_min: 0.2, z_max: 1.8}
  - {id: 21, x: 10.5, y: 3.4, z_min: 0.2, z_max: 1.8}
  - {id: 22, x: 0, y: 1, z_min: 0.2, z_max: 1.8}
  - {id: 23, x: 0, y: 2.5, z_min: 0.2, z_max: 1.8}
