"""A Gaussian-splat field with a differentiable CPU rasteriser (gsplat on CUDA)."""
