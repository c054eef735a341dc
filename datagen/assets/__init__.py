"""Assets the compositor draws from: object models (meshes in the NOCS frame) and RGB-D
backgrounds. Built-in procedural families live beside readers of real folders; all of them
produce the dataclasses of :mod:`datagen.assets.base`."""
