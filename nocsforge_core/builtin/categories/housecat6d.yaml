# The ten categories of HouseCat6D (Jung et al., CVPR 2024) with the dataset's class ids (its
# meta.txt: 1 box, 2 bottle, 3 can, 4 cup, 5 remote, 6 teapot, 7 cutlery, 8 glass, 9 shoe, 10 tube).
# The symmetries follow the NOCS rule (round categories continuous about y, a cup with a handle
# the mug rule) and a box's three 2-fold axes; HouseCat6D ships no symmetry file, so these are
# nocsforge's annotation: edit a copy where your objects differ. Sizes: metres of the box
# diagonal, household-object ranges. Only bottle and can have built-in procedural meshes; the
# others need a mesh folder (plain layout: one sub-folder per category name).
name: housecat6d
description: the ten HouseCat6D categories
categories:
  - {name: box, id: 1, symmetry: {kind: discrete, axes: [{axis: [1, 0, 0], order: 2}, {axis: [0, 1, 0], order: 2}]}, diagonal_range_m: [0.10, 0.35], orient: resting}
  - {name: bottle, id: 2, synset: "02876657", symmetry: {kind: continuous_y}, diagonal_range_m: [0.16, 0.32], orient: neck_up, builtin_meshes: true}
  - {name: can, id: 3, synset: "02946921", symmetry: {kind: continuous_y}, diagonal_range_m: [0.12, 0.20], orient: heavier_down, builtin_meshes: true}
  - {name: cup, id: 4, symmetry: {kind: mug_rule, part: handle}, diagonal_range_m: [0.10, 0.18], orient: opening_up}
  - {name: remote, id: 5, symmetry: {kind: none}, diagonal_range_m: [0.15, 0.26], orient: resting}
  - {name: teapot, id: 6, symmetry: {kind: none}, diagonal_range_m: [0.18, 0.35], orient: resting}
  - {name: cutlery, id: 7, symmetry: {kind: none}, diagonal_range_m: [0.14, 0.26], orient: resting}
  - {name: glass, id: 8, symmetry: {kind: continuous_y}, diagonal_range_m: [0.10, 0.22], orient: opening_up}
  - {name: shoe, id: 9, symmetry: {kind: none}, diagonal_range_m: [0.24, 0.36], orient: resting}
  - {name: tube, id: 10, symmetry: {kind: none}, diagonal_range_m: [0.12, 0.24], orient: resting}
