# HOPE (NVIDIA household objects for pose estimation) in the BOP format ("hope"): the objects that
# belong to a NOCS category. Ids follow the BOP release, whose 28 objects are numbered in
# alphabetical order of their names (AlphabetSoup = 1 ... Yogurt = 28); check them against your
# copy's models (the names are for people, not read). Unlisted objects are distractors (class 0):
# boxes, cartons (Milk, OrangeJuice), the Mayo and Parmesan jars, the Yogurt cup.
# Orientation: "up: auto" (nocsforge_core/mesh_orient.py), as for mesh folders. Copy this file to
# ROOT/nocsforge_bop.yaml to change it (or write "base: hope" there and list only the changes).
dataset: hope
models: models
model_unit: auto
targets: bop19
objects:
  1: {category: can, name: AlphabetSoup}
  2: {category: bottle, name: BBQSauce}
  4: {category: can, name: Cherries}
  7: {category: can, name: Corn}
  10: {category: can, name: GreenBeans}
  11: {category: bottle, name: Ketchup}
  15: {category: can, name: Mushrooms}
  16: {category: bottle, name: Mustard}
  19: {category: can, name: Peaches}
  20: {category: can, name: PeasAndCarrots}
  21: {category: can, name: Pineapple}
  24: {category: bottle, name: SaladDressing}
  26: {category: can, name: TomatoSauce}
  27: {category: can, name: Tuna}
