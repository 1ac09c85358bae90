"""A NeRF field in pure PyTorch."""
