"""The BOP dataset format (LINEMOD, LM-O and the project's synthetic instance-level data), one file concept
per module:

- :mod:`.paths`: where each file of the layout lives (names, ids, folders);
- :mod:`.ply`: PLY meshes (the object models);
- :mod:`.writer`: writing models, ``models_info.json``, ``camera.json``, images, masks, the per-scene JSON
  files and ``test_targets_bop19.json`` (used by fsnet-synth).
"""
