"""The run's folder layout (`openhype/core/run_store.py`): saving a field."""

import torch

from openhype.core import run_store
from openhype.core.run_store import RunStore, digest_of


def test_a_field_is_serialised_into_its_folder_as_the_bytes_it_is_stamped_with(tmp_path, monkeypatch):
    # the file is written straight into the field's folder (a field of millions of Gaussians is not held again
    # as its bytes in memory): the same bytes as serialised in memory, and the stamp's digest is theirs
    field = torch.nn.Linear(3, 2)
    settings = {"width": 3}
    state = {name: tensor.detach().cpu() for name, tensor in field.state_dict().items()}
    expected = run_store._torch_bytes({"kind": "linear", "config": settings, "state_dict": state})

    def in_memory(value):
        raise AssertionError("the field was serialised in memory")

    monkeypatch.setattr(run_store, "_torch_bytes", in_memory)
    store = RunStore(tmp_path / "run")
    stamp = store.save_field("linear", "linear", settings, field, {"steps": 1}, "key", {"autoencoder": "a"})
    assert store.field_file("linear").read_bytes() == expected
    assert stamp.digest == digest_of(expected) and store.field_stamp("linear").digest == stamp.digest
