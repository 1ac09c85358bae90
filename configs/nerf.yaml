# The demo with the NeRF field instead of the Gaussian splat.
# openhype demo nerf-demo --config configs/nerf.yaml
field:
  kind: nerf
train:
  steps: 1500  # the NeRF's schedule (800 steps measured 1.2-1.4 mIoU points below 1500)
