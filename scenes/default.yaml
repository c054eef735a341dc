# The built-in demo scene: procedural category meshes and procedural RGB-D table tops,
# CAMERA25 intrinsics, 3-6 category objects and 0-2 distractors per frame.
# Every key is optional; an unknown key or a bad value fails at load time.
name: default
description: built-in procedural assets, no download needed
camera:
  width: 640
  height: 480
  intrinsics: camera          # camera (CAMERA25), real (REAL275) or {fx, fy, cx, cy}
objects:
  source: builtin
  count: [3, 6]               # category objects per frame
  distractors: [0, 2]         # class-0 objects per frame
  categories: {bottle: 1, bowl: 1, camera: 1, can: 1, laptop: 1, mug: 1}
  max_per_category: 3
backgrounds:
  source: builtin
lights:
  ambient: [0.25, 0.5]
  directional: [1, 2]
  point: [0, 2]
  color_temperature_k: [3000, 7500]
  match_background: true
placement:
  margin_m: 0.01
output:
  val_fraction: 0.2
