"""Small pure loss functions shared by several algorithms. Shapes: B = batch size, D = obs width, A = action dim."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import torch as th

if TYPE_CHECKING:
    from sb3_demodice.common.buffers import TransitionBatch
    from sb3_demodice.common.policies import Discriminator


def weighted_log_likelihood(log_prob: th.Tensor, weights: th.Tensor | None = None) -> th.Tensor:
    """-mean(w * log pi(a|s)): log_prob (B,), weights (B,) or None for plain BC (Eq. 1) -> scalar."""
    if weights is None:
        return -log_prob.mean()
    return -(weights.detach() * log_prob).mean()


def self_normalized_weights(scores: th.Tensor) -> th.Tensor:
    """w_i = B * softmax(scores)_i, i.e. exp(scores) normalised to mean 1 over the batch, detached: (B,) -> (B,)."""
    return (th.softmax(scores.detach(), dim=0) * scores.shape[0]).detach()


def gradient_penalty(
    fn: Callable[[th.Tensor], th.Tensor], inputs: th.Tensor, target: float = 1.0, squared_norm: bool = False
) -> th.Tensor:
    """WGAN-GP style penalty mean((||d fn / d x|| - target)^2) at ``inputs`` (B, ...) -> scalar.

    ``target=0, squared_norm=True`` gives the zero-centred mean ||grad||^2 used on nu.
    """
    inputs = inputs.detach().requires_grad_(True)
    return input_gradient_penalty(fn(inputs), inputs, target, squared_norm)


def input_gradient_penalty(
    outputs: th.Tensor, inputs: th.Tensor, target: float = 1.0, squared_norm: bool = False
) -> th.Tensor:
    """:func:`gradient_penalty` of ``outputs`` (N,) already computed from the leaf ``inputs`` (N, ...) -> scalar.

    Lets a caller compute the penalised outputs inside a larger forward pass; rows must not depend on each other.
    """
    grad = th.autograd.grad(outputs.sum(), inputs, create_graph=True)[0].flatten(1)
    if squared_norm:
        return (grad.square().sum(dim=1) - target).square().mean() if target else grad.square().sum(dim=1).mean()
    return (grad.norm(dim=1) - target).square().mean()


def interpolate(a: th.Tensor, b: th.Tensor, generator: th.Generator | None = None) -> th.Tensor:
    """Random per-row convex combinations eps * a + (1 - eps) * b, eps ~ U(0, 1): two (B, ...) -> (B, ...).

    ``generator`` (on the tensors' device) draws eps; ``None`` is torch's global generator.
    """
    eps = th.rand(a.shape[0], *([1] * (a.dim() - 1)), device=a.device, generator=generator)
    return eps * a + (1 - eps) * b


def discriminator_loss(expert_logits: th.Tensor, union_logits: th.Tensor) -> th.Tensor:
    """Eq. 13 as a loss: -E_{D^E}[log c] - E_{D^U}[log(1 - c)], c = sigmoid(logit); two (B,) -> scalar."""
    bce = th.nn.functional.binary_cross_entropy_with_logits
    return bce(expert_logits, th.ones_like(expert_logits)) + bce(union_logits, th.zeros_like(union_logits))


#: Smoothing of Eq. 14 in the official code: r = -log(1 / (c + eps) - 1 + eps), bounded to about [-6.9, 13.8].
REWARD_EPS = 1e-3


def discriminator_reward(logits: th.Tensor) -> th.Tensor:
    """Eq. 14, r(s, a) = -log(1/c - 1) ~ log d^E/d^U, smoothed by ``REWARD_EPS`` so it stays finite: (B,) -> (B,)."""
    c = th.sigmoid(logits)
    return -th.log(1.0 / (c + REWARD_EPS) - 1.0 + REWARD_EPS)


def discriminator_accuracy(expert_logits: th.Tensor, union_logits: th.Tensor) -> th.Tensor:
    """Share of expert samples with c > 1/2 and union samples with c < 1/2: two (B,) -> scalar in [0, 1]."""
    return 0.5 * ((expert_logits > 0).float().mean() + (union_logits < 0).float().mean())


class DiscriminatorTerms(NamedTuple):
    """What one discriminator update computes; B = batch size."""

    loss: th.Tensor  # scalar: Eq. 13 as a loss plus the weighted gradient penalty
    cross_entropy: th.Tensor  # scalar: Eq. 13 as a loss
    expert_logits: th.Tensor  # (B,)
    union_logits: th.Tensor  # (B,)
    grad_penalty: th.Tensor  # scalar

    def figures(self) -> dict[str, th.Tensor]:
        """The logged figures of the step, as scalar tensors by logger key."""
        return {
            "train/discriminator_loss": self.cross_entropy,
            "train/discriminator_grad_penalty": self.grad_penalty,
            "train/discriminator_accuracy": discriminator_accuracy(self.expert_logits, self.union_logits),
        }


def discriminator_objective(
    logit_fn: Callable[[th.Tensor], th.Tensor],
    expert_inputs: th.Tensor,
    union_inputs: th.Tensor,
    grad_penalty_coef: float,
    generator: th.Generator | None = None,
) -> DiscriminatorTerms:
    """Eq. 13 as a loss plus ``grad_penalty_coef`` times a WGAN-GP penalty (centred at 1) on r of Eq. 14.

    As in the official DemoDICE code, the penalty is taken on r(s, a) = :func:`discriminator_reward` at random
    expert-union and union-union (shuffled union) interpolations of concat(s, a).

    :param logit_fn: c as logits on concatenated inputs, (N, D + A) -> (N,)
    :param expert_inputs: (B, D + A) expert concat(s, a)
    :param union_inputs: (B, D + A) union concat(s, a)
    :param generator: draws the shuffle and the interpolation coefficients (``None``: torch's global generator)
    """
    b = len(expert_inputs)
    logits = logit_fn(th.cat([expert_inputs, union_inputs]))
    grad_penalty = th.zeros((), device=logits.device)
    if grad_penalty_coef > 0:
        shuffled = union_inputs[th.randperm(len(union_inputs), device=union_inputs.device, generator=generator)]
        points = th.cat([interpolate(expert_inputs, union_inputs, generator), interpolate(union_inputs, shuffled, generator)])
        grad_penalty = gradient_penalty(lambda x: discriminator_reward(logit_fn(x)), points)
    cross_entropy = discriminator_loss(logits[:b], logits[b:])
    loss = cross_entropy + grad_penalty_coef * grad_penalty
    return DiscriminatorTerms(loss, cross_entropy, logits[:b], logits[b:], grad_penalty)


def discriminator_step(
    discriminator: Discriminator,
    expert: TransitionBatch,
    union: TransitionBatch,
    grad_penalty_coef: float,
    generator: th.Generator | None = None,
) -> DiscriminatorTerms:
    """:func:`discriminator_objective` of c on one expert and one union batch of network-layout (s, a), B rows each.

    The discriminator update DemoDICE and ISW-BC share; the caller steps on ``loss`` and records ``figures()``.
    ``generator`` draws the penalty's shuffle and interpolations (the model's ``rng``).
    """
    return discriminator_objective(
        discriminator.logits,
        discriminator.inputs(expert.observations, expert.actions),
        discriminator.inputs(union.observations, union.actions),
        grad_penalty_coef,
        generator,
    )
