# The project's synthetic data (written by `fsnet-synth`) in the NOCS layout: the default data config.
# fsnet-train generates it when data.root is absent or empty (or completes an interrupted generation), with
# fsnet-synth's config, the preset `generate.preset` and the further fsnet-synth overrides `generate.overrides`.
defaults:
  - nocs
  - _self_

root: ${paths.data_dir}/synthetic
generate:
  preset: demo              # conf/preset/
  overrides: []             # e.g. [train_frames=100, workers=2]
