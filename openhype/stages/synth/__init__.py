"""The procedural synthetic scene generator (`openhype synth`).

`generate_scene(out, SynthConfig)` writes a room of furniture made of named parts, rendered by ray
casting on the CPU, with per-pixel ids, depth, cameras in nerfstudio and COLMAP formats, surface
points and test-view prompts. See `openhype.stages.synth.generate` for the directory layout.
"""

from openhype.stages.synth.generate import generate_scene

__all__ = ["generate_scene"]
