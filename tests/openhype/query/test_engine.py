"""Geodesic traversal queries on a hand-made feature map whose pixels sit at known hierarchy levels."""

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from hyperbolic import lorentz
from openhype.core.config import AutoencoderConfig, QueryConfig
from openhype.core.errors import InputError
from openhype.query.engine import AGGREGATIONS, QueryEngine, aggregate
from openhype.stages.autoencoder_training import ImageHierarchy, train_autoencoder

DIM = 48
OBJECTS = {"chair": ["leg", "seat"], "table": ["top", "drawer"]}


@pytest.fixture(scope="module")
def world():
    generator = torch.Generator().manual_seed(0)
    unit = {name: F.normalize(torch.randn(DIM, generator=generator), dim=0)
            for name in ["chair", "table", "leg", "seat", "top", "drawer", "object", "things", "stuff", "texture"]}
    text = {}
    for obj, parts in OBJECTS.items():
        text[obj] = unit[obj]
        for part in parts:
            text[f"{part} of the {obj}"] = F.normalize(0.6 * unit[obj] + 0.8 * unit[part], dim=0)
    for phrase in ["object", "things", "stuff", "texture"]:
        text[phrase] = unit[phrase]
    hierarchies = []
    for _ in range(10):  # ten "images", each the whole hierarchy with noisy features
        names, parents = [], []
        for obj, parts in OBJECTS.items():
            names.append(obj)
            parents.append(-1)
            object_index = len(names) - 1
            for part in parts:
                names.append(f"{part} of the {obj}")
                parents.append(object_index)
        features = torch.stack([text[n] for n in names])
        features = F.normalize(features + 0.05 * torch.randn(features.shape, generator=generator), dim=-1)
        hierarchies.append(ImageHierarchy(features, torch.tensor(parents)))
    model = train_autoencoder(hierarchies, AutoencoderConfig(epochs=80, images_per_batch=5, seed=0),
                              progress=False).model

    def encode_text(strings):
        return torch.stack([text[s] for s in strings]).numpy()

    engine = QueryEngine(model, encode_text, QueryConfig())
    # a 4 x 8 map: columns 0-1 chair leg, 2-3 chair seat, 4-5 table top, 6-7 table drawer, each pixel
    # the part's latent extrapolated to the boundary (what a trained field renders)
    regions = ["leg of the chair", "seat of the chair", "top of the table", "drawer of the table"]
    with torch.no_grad():
        tangents = lorentz.to_boundary(lorentz.logmap0(model.encode(torch.stack([text[r] for r in regions]))))
    feature_map = tangents.repeat_interleave(2, dim=0)[None].expand(4, 8, -1).clone()
    return engine, feature_map, regions


def region_means(relevancy):
    return [float(relevancy[:, 2 * k:2 * k + 2].mean()) for k in range(4)]


def test_object_prompt_selects_every_part_of_the_object(world):
    engine, feature_map, _ = world
    view = engine.decode_view(feature_map)
    chair = region_means(engine.relevancy(view, "chair"))
    assert min(chair[:2]) > max(chair[2:])
    table = region_means(engine.relevancy(view, "table"))
    assert min(table[2:]) > max(table[:2])


def test_part_prompt_selects_only_that_part(world):
    engine, feature_map, regions = world
    view = engine.decode_view(feature_map)
    for index, region in enumerate(regions):
        means = region_means(engine.relevancy(view, region))
        assert int(np.argmax(means)) == index, (region, means)


def test_object_level_lies_nearer_the_origin_than_the_part_level(world):
    engine, feature_map, _ = world
    view = engine.decode_view(feature_map)
    steps = engine.step_relevancy(view, "chair")[:, 0:2].mean(dim=(0, 1))  # (T,), boundary first
    part_steps = engine.step_relevancy(view, "leg of the chair")[:, 0:2].mean(dim=(0, 1))
    # the object's relevancy peaks at a step farther along the geodesic (nearer the origin) than the part's
    assert int(steps.argmax()) > int(part_steps.argmax())


def test_decoded_view_is_reused_across_prompts(world):
    engine, feature_map, _ = world
    view = engine.decode_view(feature_map)
    assert view.decoded.shape == (4, engine.config.steps, DIM)  # four distinct features, decoded once each
    first = engine.relevancy(view, "chair")
    assert torch.equal(first, engine.relevancy(view, "chair"))
    assert set(engine._text_cache) >= {"chair", "object"}


def test_aggregations():
    relevancy = torch.tensor([[0.1, 0.9, 0.5]])
    assert float(aggregate(relevancy, "max")) == pytest.approx(0.9)
    assert float(aggregate(relevancy, "mean")) == pytest.approx(0.5)
    assert float(aggregate(relevancy, "sum")) == pytest.approx(1.5)
    weights = torch.softmax(relevancy, -1)
    assert float(aggregate(relevancy, "softmax")) == pytest.approx(float((weights * relevancy).sum()))
    assert set(AGGREGATIONS) == {"softmax", "max", "mean", "sum"}
    with pytest.raises(InputError, match="aggregation"):
        aggregate(relevancy, "median")


def test_relevancy_matches_the_release_formula(world):
    engine, feature_map, _ = world
    view = engine.decode_view(feature_map[:1, :2])
    decoded = view.decoded.float()[view.index]  # (2, T, F)
    prompt = engine.text_features(["chair"])[0]
    canonical = engine.text_features(list(engine.config.canonical_phrases))
    s_prompt = decoded @ prompt
    expected = torch.stack([torch.softmax(10 * torch.stack([s_prompt, decoded @ c], -1), -1)[..., 0]
                            for c in canonical]).min(0).values
    torch.testing.assert_close(engine.step_relevancy(view, "chair").reshape(2, -1), expected, rtol=1e-3, atol=1e-3)


def test_prompts_scored_together_match_one_at_a_time(world):
    engine, feature_map, _ = world
    view = engine.decode_view(feature_map)
    prompts = ["chair", "leg of the chair", "table"]
    together = engine.step_relevancies(view, prompts)
    assert together.shape == (len(prompts), *feature_map.shape[:2], engine.config.steps)
    for prompt, relevancy in zip(prompts, together):
        torch.testing.assert_close(relevancy, engine.step_relevancy(view, prompt))
        alone = torch.stack([torch.sigmoid(10 * (view.decoded[r].float() @ engine.text_features([prompt])[0]
                                                 - view.canonical_max[r])) for r in view.index.tolist()])
        torch.testing.assert_close(relevancy.reshape(-1, engine.config.steps), alone, rtol=1e-5, atol=1e-5)


def test_bad_feature_maps_are_input_errors(world):
    engine, feature_map, _ = world
    with pytest.raises(InputError, match="NaN"):
        engine.decode_view(torch.full((2, 2, 32), float("nan")))
    with pytest.raises(InputError, match="H, W, D"):
        engine.decode_view(torch.zeros(4, 32))


def test_the_fast_path_equals_the_exact_path_on_a_map_with_few_distinct_features(world):
    import dataclasses

    engine, feature_map, _ = world
    exact = QueryEngine(engine.autoencoder, engine.encode_text, dataclasses.replace(engine.config, exact=True))
    prompts = ["chair", "leg of the chair", "table", "drawer of the table"]
    fast_view, exact_view = engine.decode_view(feature_map), exact.decode_view(feature_map)
    assert fast_view.representatives == 4 and exact_view.representatives == 32
    for negatives in ("stepwise", "aggregated", "none"):
        torch.testing.assert_close(engine.relevancies(fast_view, prompts, negatives=negatives),
                                   exact.relevancies(exact_view, prompts, negatives=negatives), rtol=0, atol=1e-6)


def test_features_that_differ_by_less_than_the_quantum_share_a_decode_and_others_do_not(world):
    engine, feature_map, _ = world
    jitter = torch.zeros_like(feature_map)
    jitter[0, 0, 0] = 0.2 * engine.config.quantum  # the same grid cell, most likely: at most 2 more
    near = engine.decode_view(feature_map + jitter)
    assert near.representatives <= 5
    far = feature_map.clone()
    far[0, 0] += 10 * engine.config.quantum
    assert engine.decode_view(far).representatives == 5


def test_decoding_in_blocks_gives_every_pixel_its_own_geodesic_decoded(world, monkeypatch):
    import dataclasses

    import openhype.query.engine as query

    engine, feature_map, _ = world
    exact = QueryEngine(engine.autoencoder, engine.encode_text, dataclasses.replace(engine.config, exact=True,
                                                                                   decode_batch=300))
    noisy = feature_map + 0.3 * torch.randn(feature_map.shape, generator=torch.Generator().manual_seed(1))
    monkeypatch.setattr(query, "_CPU_DECODE_ROWS", 3 * exact.config.steps)  # 3 pixels a block; 32 = 10*3 + 2
    view = exact.decode_view(noisy)
    with torch.no_grad():
        c = engine.autoencoder.curvature
        points = lorentz.geodesic_to_origin(lorentz.expmap0(noisy.reshape(32, -1), c=c), exact.config.steps, c=c)
        expected = engine.autoencoder.decode(points)  # (32, T, F)
    assert view.representatives == 32
    torch.testing.assert_close(view.decoded.float(), expected.half().float(), rtol=0, atol=0)
    torch.testing.assert_close(view.canonical, expected @ engine.text_features(list(engine.config.canonical_phrases)).T)
