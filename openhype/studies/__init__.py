"""Layer 4, studies over many runs: `compare` (fields, ablations and the 2D baseline on one scene over
seeds) and `sweep/` (config grids over scenes and seeds, serially or on Ray)."""
