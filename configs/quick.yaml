# A few-minute run for trying things out: a smaller scene, fewer epochs and steps.
# openhype demo quick-demo --config configs/quick.yaml
synth:
  train_views: 16
  test_views: 4
  width: 128
  height: 96
autoencoder:
  epochs: 100
train:
  steps: 300
