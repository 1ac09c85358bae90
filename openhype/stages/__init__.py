"""Layer 1, the stages that make a run: masks and encoders, the synthetic scenes, preprocessing, the
auto-encoder's and the field's training (with the supervision targets, mask matching and the lifting of
per-Gaussian features). Each stage module owns its orchestration over a run. Imports `core` only."""
