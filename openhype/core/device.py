"""Where tensors go: the one place a device setting (`train.device`, `query.device`, ...) is resolved.

Convention: "auto" is CUDA when torch sees a GPU, else the CPU; "cuda" on a machine without one is bad
input (`InputError`, exit 2), never a silent fallback; "cpu" is always the CPU. Stages move their
field, images, targets and auto-encoder to the resolved device once; tensors made later follow their
inputs' device.
"""

from __future__ import annotations

import typing

import torch

from openhype.core.config import Device
from openhype.core.errors import InputError


def resolve_device(name: str, key: str = "device") -> torch.device:
    """The torch device of a setting value `name` (auto | cpu | cuda); `key` names the setting in errors."""
    if name == "cpu":
        return torch.device("cpu")
    if name not in typing.get_args(Device):
        raise InputError(f"{key}: {name!r} is not one of {', '.join(typing.get_args(Device))}")
    if torch.cuda.is_available():
        return torch.device("cuda")
    if name == "cuda":
        raise InputError(f"{key}: cuda was asked for, but torch sees no CUDA GPU on this machine "
                         "(use auto or cpu)")
    return torch.device("cpu")
