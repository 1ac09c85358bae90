"""The codebook of Gaussian features (`openhype.query.codebook`) and the decoded Gaussians that answer with it."""

import json

import numpy as np
import pytest
import torch

from openhype.cli import main
from openhype.core.config_loader import load_config
from openhype.core.run_store import RunStore
from openhype.query.codebook import feature_codebook
from openhype.query.engine import engine_for
from openhype.query.gaussians import decode_gaussians, gaussian_relevancies


def test_fewer_gaussians_than_the_codebook_keep_their_own_features():
    features = torch.randn(50, 4, generator=torch.Generator().manual_seed(0))
    for size in (0, 50, 64):
        codebook = feature_codebook(features, size)
        assert torch.equal(codebook.centres, features) and codebook.index.tolist() == list(range(50))


def test_well_separated_groups_get_one_centre_each():
    generator = torch.Generator().manual_seed(1)
    means = torch.randn(6, 8, generator=generator) * 10
    groups = torch.arange(600) % 6
    features = means[groups] + 0.01 * torch.randn(600, 8, generator=generator)
    codebook = feature_codebook(features, 6)
    assert codebook.size == 6 and codebook.index.dtype == torch.int32
    assert all(len(set(codebook.index[groups == group].tolist())) == 1 for group in range(6))
    assert len(set(codebook.index.tolist())) == 6
    torch.testing.assert_close(codebook.centres[codebook.index.long()], means[groups], atol=0.01, rtol=0)


def test_each_gaussian_answers_with_its_nearest_centres_decode(tiny_run):
    store = RunStore(tiny_run)
    engine = engine_for(store, load_config(overrides=["query.codebook=8"]).query)
    features = torch.randn(200, store.load_field("splat").feature_dim, generator=torch.Generator().manual_seed(2))
    gaussians = decode_gaussians(engine, features)
    assert gaussians.count == 200 and gaussians.decoded.representatives <= 8
    assert gaussians.decoded.index.shape == (200,) and gaussians.decoded.index.dtype == torch.int32
    # the expectation takes only the centres from the codebook: each Gaussian's nearest centre found by brute
    # force, and its geodesic decoded and scored as a pixel of its own (no codebook index, no spread)
    centres = feature_codebook(features, 8).centres
    nearest = torch.cdist(features, centres).argmin(dim=1)
    assert len(set(nearest.tolist())) > 1  # the Gaussians do not all share one centre
    prompts = ["red chair", "legs of the table"]
    own = engine.relevancies(engine.decode_view(centres[nearest][:, None, :]), prompts)[:, :, 0]  # (M, 200)
    torch.testing.assert_close(gaussian_relevancies(engine, gaussians, prompts), own)


def test_eval_with_a_small_codebook_caches_it_memory_mapped_and_scores_the_same_from_it(run_copy):
    codebook = ["--set", "query.codebook=16", "--set", "query.path=gaussians"]
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *codebook]) == 0
    first = json.loads((run_copy / "eval" / "splat" / "results.json").read_text())
    store = RunStore(run_copy)
    folder = store.gaussian_cache_dir("splat", "lifted")
    decoded, index = np.load(folder / "decoded.npy", mmap_mode="r"), np.load(folder / "index.npy", mmap_mode="r")
    gaussians = store.load_field("splat").num_gaussians
    assert decoded.shape[0] <= 16 and index.shape == (gaussians,) and index.dtype == np.int32
    stamp = json.loads((folder / "stamp.json").read_text())
    cached = store.decoded_gaussians("splat", "lifted", stamp["key"])
    assert all(isinstance(part, np.memmap) for part in cached.values())
    assert main(["eval", str(run_copy), "--field", "splat", "--quiet", *codebook]) == 0
    second = json.loads((run_copy / "eval" / "splat" / "results.json").read_text())
    assert second["timings"]["gaussian_decode_cached"] is True
    assert [p["iou"] for p in second["prompts"]] == pytest.approx([p["iou"] for p in first["prompts"]], abs=1e-9)
