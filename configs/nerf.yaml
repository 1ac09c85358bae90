# The demo with the NeRF field instead of the Gaussian splat.
# openhype demo nerf-demo --config configs/nerf.yaml
field:
  kind: nerf
