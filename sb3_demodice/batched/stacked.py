"""K models' parameters stacked on a leading member axis, their batched forward passes, and Adam over the stack.

Shapes: K = members, N = rows per member, F = input width. A stacked leaf has the shape (K, *one member's shape);
member i's own ``nn.Parameter`` is re-pointed at the view ``leaf[i]`` while the members train together, so each
member model sees its current weights (``predict``, callbacks) without copies.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch as th
from torch import nn
from torch.optim.adam import adam

from sb3_demodice.common.offline_algorithm import OfflineAlgorithm


class StackedParameters:
    """The parameters of K models of one architecture, one stacked leaf per parameter of each optimizer.

    The leaves follow the order of each member's ``<name>_optimizer``, so stacking and taking apart are exact.

    :param models: K models of one algorithm and architecture
    """

    def __init__(self, models: Sequence[OfflineAlgorithm]) -> None:
        self.models = list(models)
        self.names = list(models[0].optimizer_names)
        self.groups: dict[str, list[th.Tensor]] = {}
        self._leaf_of: dict[int, th.Tensor] = {}
        for name in self.names:
            member_params = [_optimizer_params(model, name) for model in models]
            leaves = []
            for column in zip(*member_params, strict=True):
                leaf = th.stack([p.detach() for p in column]).requires_grad_(True)
                for i, parameter in enumerate(column):
                    parameter.data = leaf.data[i]
                self._leaf_of[id(column[0])] = leaf
                leaves.append(leaf)
            self.groups[name] = leaves

    def leaf(self, parameter: th.Tensor) -> th.Tensor:
        """The stacked (K, ...) leaf of member 0's ``parameter``."""
        return self._leaf_of[id(parameter)]

    def all_leaves(self) -> list[th.Tensor]:
        return [leaf for name in self.names for leaf in self.groups[name]]

    def finite(self) -> th.Tensor:
        """Which members have only finite parameters: (K,) bool."""
        return th.stack([leaf.detach().isfinite().flatten(1).all(dim=1) for leaf in self.all_leaves()]).all(dim=0)

    def release(self) -> None:
        """Give every member its own copy of its parameters again (the stack is no longer shared)."""
        for name in self.names:
            for model in self.models:
                for parameter in _optimizer_params(model, name):
                    parameter.data = parameter.data.clone()


def _optimizer_params(model: OfflineAlgorithm, name: str) -> list[th.Tensor]:
    return [p for group in getattr(model, f"{name}_optimizer").param_groups for p in group["params"]]


def stacked_linear(x: th.Tensor, weight: th.Tensor, bias: th.Tensor | None) -> th.Tensor:
    """K Linear layers at once: x (K, N, F), weight (K, O, F), bias (K, O) or None -> (K, N, O)."""
    if bias is None:
        return th.bmm(x, weight.transpose(1, 2))
    return th.baddbmm(bias.unsqueeze(1), x, weight.transpose(1, 2))


def stacked_forward(module: nn.Module, params: StackedParameters, x: th.Tensor) -> th.Tensor:
    """Member 0's ``module`` (a Linear, or a Sequential of Linear and parameter-free element-wise layers) run for all
    K members at once with the stacked parameters: x (K, N, F) -> (K, N, O)."""
    layers = module if isinstance(module, nn.Sequential) else [module]
    for layer in layers:
        if isinstance(layer, nn.Linear):
            bias = None if layer.bias is None else params.leaf(layer.bias)
            x = stacked_linear(x, params.leaf(layer.weight), bias)
        elif any(True for _ in layer.parameters()):
            raise TypeError(f"Batched training supports Linear layers and parameter-free activations, not {layer}.")
        else:
            x = layer(x)
    return x


class StackedAdam:
    """Adam (or AdamW) over stacked leaves, each member with its own learning rate: the member optimizers' update.

    Adam is element-wise, so over a stack it is K independent Adams. When all members share one learning rate the
    update is torch's own (fused when the members' optimizers are); otherwise the same formula with a per-member
    step size (K, 1, ...).

    :param leaves: the stacked parameters, (K, ...) each
    :param template: member 0's optimizer (class, betas, eps, weight decay, fused)
    :param states: each member's optimizer ``state`` for the leaves' parameters (empty when not yet stepped)
    :param member_params: each member's parameters, in the order of ``leaves``
    """

    def __init__(
        self,
        leaves: list[th.Tensor],
        template: th.optim.Optimizer,
        member_optimizers: Sequence[th.optim.Optimizer],
        member_params: Sequence[Sequence[th.Tensor]],
    ) -> None:
        if type(template) not in (th.optim.Adam, th.optim.AdamW):
            raise TypeError(f"Batched training needs Adam or AdamW optimizers, got {type(template).__name__}.")
        group = template.param_groups[0]
        if group.get("amsgrad") or group.get("maximize") or group.get("capturable") or group.get("differentiable"):
            raise ValueError("Batched training supports Adam without amsgrad, maximize, capturable or differentiable.")
        self.leaves = leaves
        self.decoupled = type(template) is th.optim.AdamW or bool(group.get("decoupled_weight_decay", False))
        self.beta1, self.beta2 = group["betas"]
        self.eps, self.weight_decay = group["eps"], group["weight_decay"]
        self.fused = bool(group.get("fused")) and leaves[0].device.type in ("cpu", "cuda")
        steps = {
            float(opt.state[p]["step"]) if p in opt.state else 0.0
            for opt, ps in zip(member_optimizers, member_params, strict=True)
            for p in ps
        }
        if len(steps) != 1:
            raise ValueError("Batched members must have taken the same number of optimizer steps.")
        self.step_count = steps.pop()
        self.exp_avg, self.exp_avg_sq = [], []
        for j, leaf in enumerate(leaves):
            if self.step_count == 0:
                self.exp_avg.append(th.zeros_like(leaf, memory_format=th.contiguous_format))
                self.exp_avg_sq.append(th.zeros_like(leaf, memory_format=th.contiguous_format))
            else:
                states = [opt.state[ps[j]] for opt, ps in zip(member_optimizers, member_params, strict=True)]
                self.exp_avg.append(th.stack([s["exp_avg"] for s in states]).to(leaf.device))
                self.exp_avg_sq.append(th.stack([s["exp_avg_sq"] for s in states]).to(leaf.device))
        self._state_steps = [th.tensor(self.step_count, device=leaves[0].device if self.fused else "cpu") for _ in leaves]

    def zero_grad(self) -> None:
        for leaf in self.leaves:
            leaf.grad = None

    def step(self, lrs: Sequence[float]) -> None:
        """One Adam step of every member, member i at learning rate ``lrs[i]``."""
        leaves = [leaf for leaf in self.leaves if leaf.grad is not None]
        if not leaves:
            return
        self.step_count += 1
        if len(set(lrs)) == 1:
            self._torch_step(float(lrs[0]))
            return
        lr = th.tensor(list(lrs), device=self.leaves[0].device, dtype=self.leaves[0].dtype)
        bias1, bias2 = 1 - self.beta1**self.step_count, 1 - self.beta2**self.step_count
        with th.no_grad():
            for leaf, m, v, state_step in zip(self.leaves, self.exp_avg, self.exp_avg_sq, self._state_steps, strict=True):
                grad = leaf.grad
                if grad is None:  # as torch's Adam: a parameter without a gradient is not stepped
                    continue
                state_step += 1
                rate = lr.view(-1, *([1] * (leaf.dim() - 1)))
                if self.weight_decay:
                    if self.decoupled:
                        leaf.mul_(1 - rate * self.weight_decay)
                    else:
                        grad = grad.add(leaf, alpha=self.weight_decay)
                m.lerp_(grad, 1 - self.beta1)
                v.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
                denom = (v.sqrt() / math.sqrt(bias2)).add_(self.eps)
                leaf.addcdiv_(m * (-rate / bias1), denom)

    def _torch_step(self, lr: float) -> None:
        kwargs: dict[str, Any] = {"fused": True} if self.fused else {"foreach": False}
        # as torch's Adam: parameters without a gradient are not stepped
        stepped = [i for i, leaf in enumerate(self.leaves) if leaf.grad is not None]
        grads = [g for g in (self.leaves[i].grad for i in stepped) if g is not None]
        params, m, v, steps = (
            [items[i] for i in stepped] for items in (self.leaves, self.exp_avg, self.exp_avg_sq, self._state_steps)
        )
        with th.no_grad():
            adam(
                params, grads, m, v, [], steps, amsgrad=False,
                beta1=self.beta1, beta2=self.beta2, lr=lr, weight_decay=self.weight_decay, eps=self.eps, maximize=False,
                decoupled_weight_decay=self.decoupled, **kwargs,
            )  # fmt: skip

    def member_state(self, i: int, device: th.device) -> list[dict[str, th.Tensor]]:
        """Member i's Adam state for each leaf, in the form torch's Adam keeps it."""
        step_device = device if self.fused else th.device("cpu")
        return [
            {
                "step": th.tensor(self.step_count, dtype=th.float32, device=step_device),
                "exp_avg": m[i].clone(),
                "exp_avg_sq": v[i].clone(),
            }
            for m, v in zip(self.exp_avg, self.exp_avg_sq, strict=True)
        ]

    def snapshot(self) -> list[th.Tensor]:
        return [t.clone() for t in (*self.exp_avg, *self.exp_avg_sq)]
