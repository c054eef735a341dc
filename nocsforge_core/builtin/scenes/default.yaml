# The built-in demo scene: procedural category meshes and procedural RGB-D table tops,
# CAMERA25 intrinsics, 3-6 category objects and 0-2 distractors per frame.
# Every key is optional (the values below are the defaults); an unknown key or a bad value
# fails at load time with the key's name and what is allowed. Units: metres, degrees, pixels.
name: default
description: built-in procedural assets, no download needed
# category_set: nocs           # the categories: nocs (the six), housecat6d, boxes or a set YAML file
camera:
  width: 640
  height: 480
  intrinsics: camera          # camera (CAMERA25), real (REAL275) or {fx, fy, cx, cy}
objects:
  source: builtin             # builtin | folders (then a `folders:` list, see the README)
  count: [3, 6]               # category objects per frame
  distractors: [0, 2]         # class-0 objects per frame
  categories: {bottle: 1, bowl: 1, camera: 1, can: 1, laptop: 1, mug: 1}   # mix weights
  max_per_category: 3
  # diagonal_m: {mug: [0.12, 0.18]}   # metric box-diagonal range per category (default: real sizes)
  distractor_diagonal_m: [0.08, 0.25]
backgrounds:
  source: builtin             # builtin | folders
lights:
  ambient: [0.25, 0.5]
  directional: [1, 2]         # number of directional lights
  point: [0, 2]               # number of point lights
  directional_intensity: [1.5, 4.0]
  point_intensity: [0.5, 2.0]
  color_temperature_k: [3000, 7500]
  match_background: true      # scale by the background's brightness; first light from its light hint
placement:
  margin_m: 0.01              # gap between object footprints
  max_tries: 60               # candidate positions per object
  image_margin_px: 10         # object centres at least this far inside the image
  min_distance_m: 0.25        # from the camera
  plane_inlier_threshold_m: 0.012
  max_plane_angle_deg: 85     # support-plane normal vs the camera's up (-y)
render:
  occlusion_tolerance_m: 0.01 # background depth must be this much in front to hide an object
  handle_min_pixels: 10       # visible handle pixels for handle_visibility = 1
  min_visible_pixels: 1
  max_attempts: 5             # resampling attempts before a frame is skipped
harmonize:
  enabled: true
  color_jitter: 0.06          # relative colour gain per object
  blur_sigma_px: [0.0, 0.8]
  match_noise: true           # add the image noise measured in the background
output:
  val_fraction: 0.2           # of --frames (or --val-frames)
  png_compression: 1
  depth_sensor: []            # e.g. [{name: depth, model: structured_light, p: 1.0}]
shape_augment: []             # e.g. [{name: box_scale, p: 0.5}, {name: nonlinear, p: 0.3}]
