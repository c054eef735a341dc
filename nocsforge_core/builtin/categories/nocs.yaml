# The six categories of NOCS (Wang et al., CVPR 2019): CAMERA25 and REAL275. The default set.
# Ids, synsets and the symmetry rule are the benchmark's; the size ranges are nocsforge's
# (real objects in REAL275 / ShapeNet-sized household objects), metres of the box diagonal.
name: nocs
description: the six NOCS categories (CAMERA25 / REAL275)
categories:
  - {name: bottle, id: 1, synset: "02876657", symmetry: {kind: continuous_y}, diagonal_range_m: [0.16, 0.32], orient: neck_up, builtin_meshes: true}
  - {name: bowl, id: 2, synset: "02880940", symmetry: {kind: continuous_y}, diagonal_range_m: [0.13, 0.24], orient: opening_up, builtin_meshes: true}
  - {name: camera, id: 3, synset: "02942699", symmetry: {kind: none}, diagonal_range_m: [0.12, 0.20], orient: resting, builtin_meshes: true}
  - {name: can, id: 4, synset: "02946921", symmetry: {kind: continuous_y}, diagonal_range_m: [0.12, 0.20], orient: heavier_down, builtin_meshes: true}
  - {name: laptop, id: 5, synset: "03642806", symmetry: {kind: none}, diagonal_range_m: [0.30, 0.48], orient: resting, builtin_meshes: true}
  - {name: mug, id: 6, synset: "03797390", symmetry: {kind: mug_rule, part: handle}, diagonal_range_m: [0.12, 0.18], orient: opening_up, builtin_meshes: true}
