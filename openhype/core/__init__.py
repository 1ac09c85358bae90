"""Layer 0, what every other layer stands on: errors, atomic writes, the config and device settings, the
run directory and its file formats (`run_store`, `mask_data`, `latents`, `mask_tree`), and the inputs: scene
loaders (`data/`) and evaluation label files (`labels/`). Imports nothing else of openhype."""
