"""OpenHype: hierarchical open-vocabulary 3D scene understanding with hyperbolic fields."""

__version__ = "0.1.0"
