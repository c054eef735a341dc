# A set showing discrete symmetries (rotation error is the minimum over each group): a
# rectangular box looks the same after a half turn about any of its three axes (4 poses), a
# box with a square base also after quarter turns about y (8 poses), a cylinder whose two ends
# look alike is continuous about y with a half turn about x. Sizes: metres of the box diagonal.
name: boxes
description: boxes and a two-ended cylinder, discrete symmetries
categories:
  - {name: box, id: 1, symmetry: {kind: discrete, axes: [{axis: [1, 0, 0], order: 2}, {axis: [0, 1, 0], order: 2}]}, diagonal_range_m: [0.10, 0.35], orient: resting}
  - {name: square_box, id: 2, symmetry: {kind: discrete, axes: [{axis: [0, 1, 0], order: 4}, {axis: [1, 0, 0], order: 2}]}, diagonal_range_m: [0.10, 0.30], orient: resting}
  - {name: cylinder, id: 3, symmetry: {kind: continuous_y, axes: [{axis: [1, 0, 0], order: 2}]}, diagonal_range_m: [0.10, 0.25], orient: heavier_down}
