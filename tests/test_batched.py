"""BatchedRuns: K members trained by one batched update are the K standalone runs, and stay ordinary models."""

from __future__ import annotations

import csv
import math
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure

from sb3_demodice import BC, BCND, ISWBC, BatchedRuns, DemoDICE, NonFiniteError, ValueDICE, train_members
from sb3_demodice.batched import batch_key

#: A large Adam eps: the batched matmuls round differently from the standalone ones, and Adam's g / (|g| + eps)
#: turns rounding noise in near-zero gradient entries into steps up to the learning rate when eps is 1e-8; with
#: eps = 1e-3 what is left to compare is everything else (draws, losses, gradients, the update rule).
SMALL: dict[str, Any] = {
    "policy_kwargs": {"net_arch": [16, 16], "optimizer_kwargs": {"eps": 1e-3, "fused": True}},
    "batch_size": 16,
}

#: algorithm, shared kwargs, per-member kwargs (3 members)
CASES: list[tuple[type, dict[str, Any], dict[str, list[Any]]]] = [
    (DemoDICE, {"learning_rate": 1e-3}, {"alpha": [0.0, 0.05, 0.5], "critic_learning_rate": [3e-4, 1e-3, 3e-3]}),
    (DemoDICE, {"pretrain_discriminator_steps": 3, "absorbing": False}, {"discriminator_gradient_penalty": [1.0, 10.0, 5.0]}),
    (DemoDICE, {"discriminator_action_input": "scaled"}, {"alpha": [0.0, 0.05, 0.5]}),
    (DemoDICE, {"discriminator_gradient_penalty": 0.0}, {"expert_bc_coef": [0.5, 1.0, 3.0]}),
    (DemoDICE, {"episode_split_every": 2}, {"alpha": [0.0, 0.05, 0.5]}),
    (DemoDICE, {"episode_split_every": 2, "episode_split_warmup": 3}, {"critic_learning_rate": [3e-4, 1e-3, 3e-3]}),
    (BC, {}, {"beta": [0.1, 0.5, 0.9], "learning_rate": [1e-4, 3e-4, 1e-3]}),
    (ISWBC, {}, {"weight_threshold": [0.0, 0.5, 1.0]}),
    (ValueDICE, {}, {"learning_rate": [1e-5, 1e-4, 1e-3], "replay_regularization": [0.0, 0.1, 1.0]}),
]
SEEDS = [3, 0, 7]


def flat(model) -> th.Tensor:
    return th.cat([p.detach().flatten() for p in model.policy.parameters()])


def standalone(algo, datasets, i: int, shared, per_member, seed: int, **extra):
    kwargs = {**SMALL, **shared, **{k: v[i] for k, v in per_member.items()}, **extra}
    return algo("MlpPolicy", "Pendulum-v1", datasets["expert"], datasets["random"], seed=seed, **kwargs)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0].__name__}-{'-'.join(c[2])}")
def test_members_are_the_standalone_runs(case, pendulum_datasets):
    algo, shared, per_member = case
    runs = train_members(
        algo, "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"], seeds=SEEDS,
        **SMALL, **shared, **per_member,
    )  # fmt: skip
    alone = [standalone(algo, pendulum_datasets, i, shared, per_member, s) for i, s in enumerate(SEEDS)]
    for member, model in zip(runs, alone, strict=True):
        assert th.equal(flat(member), flat(model))  # the same initial parameters
    runs.learn(6, log_interval=4)
    for model in alone:
        model.learn(6, log_interval=4)
    for member, model in zip(runs, alone, strict=True):
        assert th.equal(member.rng.get_state(), model.rng.get_state())  # every draw the same, in the same order
        assert member.num_timesteps == model.num_timesteps == 6
        th.testing.assert_close(flat(member), flat(model), rtol=0, atol=2e-6)
        moved = (flat(member) - flat(standalone(algo, pendulum_datasets, 0, shared, per_member, member.seed))).abs().max()
        assert moved > 1e-4  # the comparison is not between untrained models
        for name in member.optimizer_names:  # the optimizer state is the member's own again
            a, b = getattr(member, f"{name}_optimizer"), getattr(model, f"{name}_optimizer")
            assert a.param_groups[0]["lr"] == pytest.approx(b.param_groups[0]["lr"])
            for p, q in zip(a.param_groups[0]["params"], b.param_groups[0]["params"], strict=True):
                assert float(a.state[p]["step"]) == float(b.state[q]["step"]) > 0
                th.testing.assert_close(a.state[p]["exp_avg"], b.state[q]["exp_avg"], rtol=0, atol=1e-5)


def test_members_split_episodes_as_standalone_runs(pendulum_datasets):
    """episode_split_every: each member's kept rows are its standalone run's, a strict subset of D^U's episodes."""
    kwargs = {**SMALL, "episode_split_every": 3}
    data = pendulum_datasets["expert"], pendulum_datasets["random"]
    runs = train_members(DemoDICE, "MlpPolicy", "Pendulum-v1", *data, seeds=[0, 1], **kwargs).learn(7)
    for member in runs:
        model = DemoDICE("MlpPolicy", "Pendulum-v1", *data, seed=member.seed, **kwargs).learn(7)
        assert member._kept_rows is not None and model._kept_rows is not None
        assert th.equal(member._kept_rows, model._kept_rows) and 0 < int(member._kept_rows.sum()) < len(member._kept_rows)
        th.testing.assert_close(flat(member), flat(model), rtol=0, atol=2e-6)


def test_first_update_matches_with_torch_default_adam(pendulum_datasets):
    """With Adam's default eps (1e-8) the first DemoDICE update agrees to 1e-6 but for a few entries whose gradient
    is rounding noise around 0: there g / (|g| + eps) differs by up to 1, so the entry by up to the learning rate."""
    kwargs = {"policy_kwargs": {"net_arch": [16, 16]}, "batch_size": 16, "learning_rate": 1e-3}
    runs = train_members(DemoDICE, "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"],
                         seeds=[0, 1], **kwargs).learn(1)  # fmt: skip
    for member in runs:
        model = DemoDICE("MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"],
                         seed=member.seed, **kwargs).learn(1)  # fmt: skip
        diff = (flat(member) - flat(model)).abs()
        assert (diff > 1e-6).float().mean() < 0.01 and diff.max() <= 1e-3 + 1e-6


def test_members_are_ordinary_models(pendulum_datasets, tmp_path):
    runs = train_members(BC, "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"],
                         seeds=[0, 1], **SMALL).learn(5)  # fmt: skip
    member = runs[1]
    member.save(tmp_path / "member.zip")
    loaded = BC.load(tmp_path / "member.zip")
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_array_equal(member.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    mean, _ = evaluate_policy(member, member.get_env(), n_eval_episodes=1)
    assert math.isfinite(mean)
    before = flat(runs[0]).clone()
    member.learn(3, reset_num_timesteps=False)  # continues alone, without touching the other member
    assert member.num_timesteps == 8 and th.equal(flat(runs[0]), before)


def test_callbacks_and_logs_are_per_member(pendulum_datasets, tmp_path):
    class StopAt(BaseCallback):
        def __init__(self, stop: int) -> None:
            super().__init__()
            self.stop, self.steps = stop, 0

        def _on_step(self) -> bool:
            self.steps += 1
            return self.num_timesteps < self.stop

    runs = train_members(BC, "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"],
                         seeds=[0, 1, 2], **SMALL)  # fmt: skip
    for i, model in enumerate(runs):
        model.set_logger(configure(str(tmp_path / f"m{i}"), ["csv"]))
    callbacks = [StopAt(100), StopAt(4), StopAt(100)]
    runs.learn(10, callback=callbacks, log_interval=2)
    assert [c.steps for c in callbacks] == [10, 4, 10]
    assert [m.num_timesteps for m in runs] == [10, 4, 10]
    for i, rows in enumerate(_csv_rows(tmp_path / f"m{i}" / "progress.csv") for i in range(3)):
        assert len(rows) == (5 if i != 1 else 2) and all(math.isfinite(float(r["train/actor_loss"])) for r in rows)
    with pytest.raises(ValueError, match="one per member"):
        runs.learn(2, callback=StopAt(3))


def _csv_rows(path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def test_a_non_finite_member_stops_alone(pendulum_datasets):
    class Poison(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 6:
                with th.no_grad():
                    self.model.policy.actor.mu.weight[0, 0] = math.nan  # a view into the stacked parameters
            return True

    per_member = {"learning_rate": [1e-3, 3e-4, 1e-3]}
    runs = train_members(BC, "MlpPolicy", "Pendulum-v1", pendulum_datasets["expert"], pendulum_datasets["random"],
                         seeds=SEEDS, **SMALL, **per_member)  # fmt: skip
    with pytest.warns(RuntimeWarning, match="member 1"):
        runs.learn(12, callback=lambda i, model: Poison() if i == 1 else None, log_interval=4)
    assert list(runs.errors) == [1] and isinstance(runs.errors[1], NonFiniteError)
    assert "member 1 (seed 0)" in str(runs.errors[1]) and "at step 7" in str(runs.errors[1])
    assert th.isfinite(flat(runs[1])).all()  # restored to its last finite state (step 4)
    for i in (0, 2):
        model = standalone(BC, pendulum_datasets, i, {}, per_member, SEEDS[i]).learn(12)
        assert runs[i].num_timesteps == 12
        th.testing.assert_close(flat(runs[i]), flat(model), rtol=0, atol=2e-6)


def test_members_that_can_not_share_a_batch_are_refused(pendulum_datasets):
    e, r = pendulum_datasets["expert"], pendulum_datasets["random"]
    with pytest.raises(ValueError, match="batch_size"):
        train_members(BC, "MlpPolicy", "Pendulum-v1", e, r, seeds=[0, 1], batch_size=[16, 32])
    with pytest.raises(ValueError, match="beta = 0"):
        train_members(BC, "MlpPolicy", "Pendulum-v1", e, r, seeds=[0, 1], beta=[0.0, 0.5], **SMALL)
    with pytest.raises(ValueError, match="whether expert_bc_coef is 0"):
        train_members(DemoDICE, "MlpPolicy", "Pendulum-v1", e, r, seeds=[0, 1], expert_bc_coef=[0.0, 1.0], **SMALL)
    split = [DemoDICE("MlpPolicy", "Pendulum-v1", e, r, episode_split_every=every, **SMALL) for every in (0, 10)]
    with pytest.raises(ValueError, match=r"settings \(episode_split_every: 0 vs 10\)"):
        BatchedRuns(split)
    with pytest.raises(ValueError, match=r"policy \(net_arch: \{'pi': \[16, 16\]\} vs \{'pi': \[8\]\}"):
        BatchedRuns(
            [
                BC("MlpPolicy", "Pendulum-v1", e, r, **SMALL),
                BC("MlpPolicy", "Pendulum-v1", e, r, policy_kwargs={"net_arch": [8]}),
            ]
        )
    with pytest.raises(TypeError, match="no batched update"):
        BatchedRuns([BCND("MlpPolicy", "Pendulum-v1", e, r, n_policies=2, policy_steps=2)])
    models = [BC("MlpPolicy", "Pendulum-v1", e, r, seed=s, beta=b, **SMALL) for s, b in ((0, 0.2), (1, 0.7))]
    assert batch_key(models[0]) == batch_key(models[1])


def test_members_on_different_data_sample_their_own(pendulum_datasets):
    """A sweep's seeds pick different episodes: members on different data (and normalisers) batch too."""
    e, r = pendulum_datasets["expert"], pendulum_datasets["random"]
    pairs, seeds = [(e, r), (r, e), (e, r)], [0, 1, 2]

    def build(i: int) -> DemoDICE:
        return DemoDICE("MlpPolicy", "Pendulum-v1", *pairs[i], seed=seeds[i], **SMALL)

    runs = BatchedRuns([build(i) for i in range(3)]).learn(5)
    assert runs[0].union_buffer is runs[2].union_buffer and runs[0].union_buffer is not runs[1].union_buffer
    for i, member in enumerate(runs):
        model = build(i).learn(5)
        assert th.equal(member.rng.get_state(), model.rng.get_state())
        th.testing.assert_close(flat(member), flat(model), rtol=0, atol=2e-6)
