# YCB-Video in the BOP format (bop.felk.cvut.cz/datasets, "ycbv"): the objects that belong to a
# NOCS category. Object ids and names as in the BOP release (obj_000001 = 002_master_chef_can ...).
# Unlisted objects are distractors (class 0): boxes, the banana, the pitcher (a jug, not a mug),
# tools, the wood block, the foam brick, and 010_potted_meat_can (a rectangular tin: the NOCS
# "can" category is cylindrical). Orientation: "up: auto", as for mesh folders
# (nocsforge_core/mesh_orient.py); where models_info.json gives a continuous symmetry axis for a
# bottle / bowl / can, that axis is up. Copy this file to ROOT/nocsforge_bop.yaml to change it
# (or write "base: ycbv" there and list only the objects you change).
dataset: ycbv
models: models
model_unit: auto
targets: bop19
objects:
  1: {category: can, name: 002_master_chef_can}
  4: {category: can, name: 005_tomato_soup_can}
  5: {category: bottle, name: 006_mustard_bottle}
  6: {category: can, name: 007_tuna_fish_can}
  12: {category: bottle, name: 021_bleach_cleanser}
  13: {category: bowl, name: 024_bowl}
  14: {category: mug, name: 025_mug}
