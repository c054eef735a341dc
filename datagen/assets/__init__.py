"""Assets the compositor draws from: object models (meshes in the NOCS frame) and RGB-D
backgrounds, as the records of :mod:`datagen.assets.base`.

- :mod:`.sources`: the two source interfaces (``MeshSource``, ``BackgroundSource``) and the
  built-in sources; users' folders implement them in :mod:`.mesh_folders` (indexing in
  :mod:`.mesh_index`; one file prepared by :mod:`.mesh_clean`, :mod:`.mesh_load`,
  :mod:`.mesh_handles`) and :mod:`.background_folders` (file readers in
  :mod:`.background_readers`).
- :mod:`.procedural_meshes` and :mod:`.procedural_backgrounds`: the built-in families
  (:mod:`.mesh_parts` holds the mesh building blocks).
- :mod:`.library`: the assets of one scene (sources picked by the scene, deformed instances,
  background statistics, planes from :mod:`.planes`); :mod:`.cache`: content-keyed disk caches.
"""
