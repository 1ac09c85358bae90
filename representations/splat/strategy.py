"""Densification and pruning of Gaussians (the INRIA / gsplat DefaultStrategy schedule, on any device).

Convention: as in gsplat, the strategy object holds hyperparameters only; everything that changes
during training (screen-space gradient accumulators, visit counts, the scene scale, the random
generator for splits) lives in the `state` dict made by `initialize_state`. `params` is the
field's ParameterDict (names of `gaussians.PARAMETER_NAMES`); `meta` is the rasteriser's meta
(means2d (N, 2) with its gradient retained, radii (N, 2), width, height). The state's tensors live on
the parameters' device (moved there at each step, should the field have moved), and every tensor made
here is made on it: the split noise alone is drawn on the CPU generator and moved, so a seed splits alike
on every device.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any

import torch

from representations.splat import param_ops
from representations.splat.config import StrategyConfig


@dataclasses.dataclass(frozen=True)
class DefaultStrategy(StrategyConfig):
    """The densification schedule with the hyperparameters of a `StrategyConfig`."""

    @classmethod
    def from_config(cls, config: StrategyConfig) -> DefaultStrategy:
        return cls(**dataclasses.asdict(config))

    def initialize_state(self, n_gaussians: int, scene_scale: float, seed: int = 0,
                         device: torch.device | str = "cpu") -> dict[str, Any]:
        generator = torch.Generator(device="cpu").manual_seed(seed)
        return {"grad2d": torch.zeros(n_gaussians, device=device), "count": torch.zeros(n_gaussians, device=device),
                "scene_scale": float(scene_scale), "generator": generator}

    def step_pre_backward(self, meta: dict) -> None:
        """Keep the gradient of the 2D means (a non-leaf tensor) for `step_post_backward`."""
        if meta["means2d"].requires_grad:
            meta["means2d"].retain_grad()

    def step_post_backward(self, params: torch.nn.ParameterDict, optimizer: torch.optim.Optimizer | None,
                           state: dict, step: int, meta: dict) -> dict[str, int]:
        """Accumulate statistics; grow, prune and reset on schedule. Returns what was done."""
        report = {"duplicated": 0, "split": 0, "pruned": 0, "reset": 0}
        if step >= self.refine_stop_iter:
            return report
        device = params["means"].device
        for key in ("grad2d", "count"):
            state[key] = state[key].to(device)
        self._accumulate(params, state, meta)
        if step > self.refine_start_iter and step % self.refine_every == 0:
            report["duplicated"], report["split"] = self._grow(params, optimizer, state)
            report["pruned"] = self._prune(params, optimizer, state, step)
            state["grad2d"].zero_()
            state["count"].zero_()
        if step > 0 and step % self.reset_every == 0:
            param_ops.reset_opacity(params, optimizer, self.reset_opacity)
            report["reset"] = 1
        return report

    def _accumulate(self, params, state: dict, meta: dict) -> None:
        n, device = params["means"].shape[0], params["means"].device
        if state["grad2d"].shape[0] != n:  # e.g. after loading a checkpoint of another size
            state["grad2d"], state["count"] = torch.zeros(n, device=device), torch.zeros(n, device=device)
        grad = meta["means2d"].grad
        if grad is None:
            return
        grad = grad.detach().reshape(-1, 2).to(state["grad2d"].device).clone()
        # Normalise to NDC-like units so the threshold does not depend on the resolution.
        grad[:, 0] *= meta["width"] / 2.0
        grad[:, 1] *= meta["height"] / 2.0
        visible = (meta["radii"].reshape(n, -1) > 0).all(-1).to(state["grad2d"].device)
        state["grad2d"][visible] += grad[visible].norm(dim=-1)
        state["count"][visible] += 1

    def _grow(self, params, optimizer, state: dict) -> tuple[int, int]:
        mean_grad = state["grad2d"] / state["count"].clamp_min(1)
        high = mean_grad > self.grow_grad2d
        small = params["log_scales"].detach().exp().amax(-1) <= self.grow_scale3d * state["scene_scale"]
        room = max(0, self.max_gaussians - params["means"].shape[0])
        dupli = high & small
        dupli &= torch.cumsum(dupli.long(), 0) <= room
        n_dupli = int(dupli.sum())
        if n_dupli:
            param_ops.duplicate(params, optimizer, dupli)
            self._extend_state(state, dupli)
        is_split = torch.cat([high & ~small, torch.zeros(n_dupli, dtype=torch.bool, device=high.device)])
        is_split &= torch.cumsum(is_split.long(), 0) <= max(0, room - n_dupli)
        n_split = int(is_split.sum())
        if n_split:
            param_ops.split(params, optimizer, is_split, state["generator"], self.split_scale_divisor)
            rest = (~is_split).nonzero().squeeze(1)
            chosen = is_split.nonzero().squeeze(1)
            for key in ("grad2d", "count"):
                state[key] = torch.cat([state[key][rest], state[key][chosen].repeat(2)])
        refused = int(high.sum()) - n_dupli - n_split
        if refused and not state.get("capped"):
            warnings.warn(f"densification reached field.splat.strategy.max_gaussians={self.max_gaussians:,}: "
                          f"{refused:,} Gaussians that would grow did not (raise it for a larger splat)", stacklevel=2)
        state["capped"] = state.get("capped", 0) + refused
        return n_dupli, n_split

    def _prune(self, params, optimizer, state: dict, step: int) -> int:
        prune = torch.sigmoid(params["opacity_logits"].detach()) < self.prune_opa
        if step > self.reset_every:
            too_big = params["log_scales"].detach().exp().amax(-1) > self.prune_scale3d * state["scene_scale"]
            prune |= too_big
        if prune.all():  # never remove every Gaussian
            prune[torch.argmax(params["opacity_logits"].detach())] = False
        n_prune = int(prune.sum())
        if n_prune:
            param_ops.remove(params, optimizer, prune)
            keep = (~prune).nonzero().squeeze(1)
            for key in ("grad2d", "count"):
                state[key] = state[key][keep]
        return n_prune

    @staticmethod
    def _extend_state(state: dict, chosen: torch.Tensor) -> None:
        for key in ("grad2d", "count"):
            state[key] = torch.cat([state[key], state[key][chosen]])
