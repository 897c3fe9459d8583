# The larger synthetic training split (`fsnet-synth +preset=demo_large`: 5x the demo training frames over 16
# instances per category; the same test split as the demo data, byte for byte).
defaults:
  - synthetic
  - _self_

root: ${paths.data_dir}/synthetic_large
generate:
  preset: demo_large
