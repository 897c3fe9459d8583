# Whole frames of the larger synthetic training split (`fsnet-synth +preset=demo_large`), for the detector.
defaults:
  - frames
  - _self_

root: ${paths.data_dir}/synthetic_large
generate:
  preset: demo_large
