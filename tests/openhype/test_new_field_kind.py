"""A field kind is one registry entry: a toy field registered here, in the test, trains, evaluates and
exports through the CLI with no other change to the project (its settings come with its config class)."""

import dataclasses
import json

import numpy as np
import torch
from plyfile import PlyData

from openhype.cli import main
from representations.base import Camera, ExportedPoints, ExportOptions, RenderOutput, SceneField, SceneInit
from representations.ply import FEATURE_PREFIX, vertex_table
from representations.registry import FIELD_REGISTRY, FieldKind
from representations.settings import setting


@dataclasses.dataclass
class DirectionFieldConfig:
    feature_dim: int = setting(32, minimum=1)
    hidden: int = setting(16, minimum=1)
    lr: float = setting(1e-2, above=0)


class DirectionField(SceneField):
    """Colour and feature as functions of the ray direction only (a sky box): a real, trainable field."""

    rgb_loss = "mse"

    def __init__(self, config: DirectionFieldConfig):
        super().__init__()
        self.feature_dim = config.feature_dim
        self.lr = config.lr
        self.network = torch.nn.Sequential(torch.nn.Linear(3, config.hidden), torch.nn.ReLU(),
                                           torch.nn.Linear(config.hidden, 3 + config.feature_dim))

    def render(self, camera: Camera, pixels=None) -> RenderOutput:
        _, directions = camera.rays(pixels, device=self.device)
        out = self.network(directions)
        rgb, feature = torch.sigmoid(out[:, :3]), out[:, 3:]
        ones = torch.ones(len(directions), device=self.device)
        if pixels is None:
            shape = (camera.height, camera.width)
            rgb, feature, ones = rgb.reshape(*shape, 3), feature.reshape(*shape, -1), ones.reshape(shape)
        return RenderOutput(rgb=rgb, feature=feature, depth=ones, opacity=ones)

    def param_groups(self):
        return [{"params": list(self.network.parameters()), "lr": self.lr}]

    def training_view(self, camera, step, generator):
        return camera, torch.randint(0, camera.width * camera.height, (64,), generator=generator)


def build_direction_field(config: DirectionFieldConfig, init: SceneInit) -> DirectionField:
    return DirectionField(config)


def export_unit_sphere(field: DirectionField, cameras: list[Camera], options: ExportOptions) -> ExportedPoints:
    """One point per direction of the first camera's pixels, on the unit sphere around it."""
    origins, directions = cameras[0].rays()
    with torch.no_grad():
        features = field.render(cameras[0]).feature.reshape(len(directions), -1)
    points = (origins + directions)[: options.max_points].numpy()
    columns = {axis: points[:, index] for index, axis in enumerate("xyz")}
    columns.update({f"{FEATURE_PREFIX}{i}": features[: len(points), i].numpy() for i in range(field.feature_dim)})
    return ExportedPoints(vertex_table(columns), "point_cloud", {"points": "unit sphere"}, field.feature_dim)


def test_a_registered_toy_field_trains_evaluates_and_exports_through_the_cli(run_copy, tmp_path, monkeypatch):
    monkeypatch.setitem(FIELD_REGISTRY, "direction", FieldKind(build_direction_field, DirectionFieldConfig,
                                                               export_unit_sphere))
    run = str(run_copy)
    assert main(["train", run, "--field", "direction", "--steps", "3", "--quiet",
                 "--set", "field.direction.hidden=8"]) == 0
    assert main(["eval", run, "--field", "direction", "--quiet"]) == 0
    results = json.loads((run_copy / "eval" / "direction" / "results.json").read_text())
    assert results["field"] == "direction" and results["summary"]["overall"]["count"] > 0
    out = tmp_path / "direction.ply"
    assert main(["export", run, str(out), "--field", "direction", "--max-points", "100"]) == 0
    vertex = PlyData.read(str(out))["vertex"]
    assert len(vertex.data) == 100 and np.isfinite(np.asarray(vertex["f_hyp_31"])).all()
    saved = torch.load(run_copy / "field" / "direction" / "field.pt", weights_only=False)
    assert saved["kind"] == "direction" and saved["config"]["hidden"] == 8
    # its settings are checked like any other: a value outside the declared domain is refused
    assert main(["train", run, "--field", "direction", "--steps", "3", "--quiet",
                 "--set", "field.direction.hidden=0"]) == 2
