# The project's synthetic LINEMOD-like data in the BOP layout (fsnet-synth +preset=linemod_demo: the 13 objects
# with LINEMOD's ids, diameters and symmetric eggbox 10 / glue 11, LINEMOD's camera, 1200 train / 200 test images).
# fsnet-train generates it when data.root is absent or empty (or completes an interrupted generation);
# `data.generate.preset=linemod_like data.root=...` for the larger split.
defaults:
  - linemod
  - _self_

root: ${paths.data_dir}/synthetic_linemod
generate:
  preset: linemod_demo      # conf/preset/
  overrides: []             # further fsnet-synth overrides, e.g. [workers=2]
train_split: train
