# The project's synthetic data (written by `fsnet-synth`) in the NOCS layout: the default data config.
defaults:
  - nocs
  - _self_

root: ${paths.data_dir}/synthetic
