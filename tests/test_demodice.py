"""DemoDICE: its losses equal the paper's formulas, it approaches a tabular MDP's optimum, it finds the expert in data.

Tabular check (``test_demodice_recovers_tabular_optimum``): a 5-state, 3-action MDP with one-hot observations. Each
discrete action a is a fixed continuous action tanh(u_a), with u_a the corners of a triangle in R^2; the discriminator
and nu see one-hot states and those action vectors. With a state-independent std the weighted-BC optimum (Eq. 18)
puts the actor's pre-tanh mean mu(s) at sum_a pi(a|s) u_a, so pi(.|s) is read back as the barycentric coordinates of
mu(s): exact for this policy class, so the extracted policy must approach pi* itself.
"""

from __future__ import annotations

import dataclasses
import math
from collections import defaultdict
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from scipy.optimize import minimize
from stable_baselines3.common.logger import KVWriter, Logger

from sb3_demodice import DemoDICE, NonFiniteError, train_members
from sb3_demodice.batched.updates import BatchedDemoDICE
from sb3_demodice.common.buffers import TransitionBatch
from sb3_demodice.common.losses import (
    discriminator_loss,
    discriminator_objective,
    discriminator_reward,
    gradient_penalty,
    interpolate,
)
from sb3_demodice.data.loader import load_transitions
from sb3_demodice.data.transitions import SOURCE_EXPERT, SOURCE_NON_EXPERT
from sb3_demodice.demodice.demodice import (
    absorbing_log_ratio,
    actor_loss,
    advantage,
    nu_loss_terms,
    split_episodes,
    weight_source_sums,
)

N_STATES, N_ACTIONS, GAMMA, ALPHA = 5, 3, 0.9, 1.0
#: Pre-tanh action vectors of the three discrete actions: corners of a triangle, so barycentric coordinates exist.
CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small-network updates are slower on several threads of a shared CPU than on one."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


# ---------------------------------------------------------------------------------------------- tabular maths


def tabular_mdp(seed: int = 2) -> dict[str, np.ndarray]:
    """Deterministic random T (S, A, S), p0 (S,), an expert (0.9 on a best action) and a worse policy.

    T is deterministic because DemoDICE, like the official code, estimates Eq. 17 with one sampled s' inside the
    exp: under stochastic T that estimator is biased (Jensen) and its minimiser is not Eq. 17's.
    """
    rng = np.random.default_rng(seed)
    transitions = np.eye(N_STATES)[rng.integers(0, N_STATES, (N_STATES, N_ACTIONS))]
    p0 = rng.dirichlet(np.ones(N_STATES))
    best = rng.integers(0, N_ACTIONS, N_STATES)
    bad = (best + 1 + rng.integers(0, N_ACTIONS - 1, N_STATES)) % N_ACTIONS
    expert, worse = np.full((2, N_STATES, N_ACTIONS), 0.05)
    expert[np.arange(N_STATES), best] = 0.9
    worse[np.arange(N_STATES), bad] = 0.9
    return {"T": transitions, "p0": p0, "pi_expert": expert, "pi_worse": worse}


def occupancy(transitions: np.ndarray, p0: np.ndarray, pi: np.ndarray, gamma: float) -> np.ndarray:
    """d^pi(s, a) = (1 - gamma) sum_t gamma^t P(s_t = s, a_t = a), exactly: (S, A)."""
    p_pi = np.einsum("sa,sat->st", pi, transitions)
    state = (1 - gamma) * np.linalg.solve(np.eye(N_STATES) - gamma * p_pi.T, p0)
    return state[:, None] * pi


def solve_primal(d_e: np.ndarray, d_u: np.ndarray, transitions: np.ndarray, p0: np.ndarray, gamma: float, alpha: float):
    """max_d -KL(d || d^E) - alpha KL(d || d^U) under the Bellman flow constraints (Eqs. 5-7), by SLSQP."""
    flat_e, flat_u = d_e.ravel(), d_u.ravel()

    def negative_objective(d: np.ndarray) -> tuple[float, np.ndarray]:
        d = np.maximum(d, 1e-300)
        log_e, log_u = np.log(d / flat_e), np.log(d / flat_u)
        return float(d @ log_e + alpha * d @ log_u), log_e + 1 + alpha * (log_u + 1)

    flow = np.kron(np.eye(N_STATES), np.ones(N_ACTIONS)) - gamma * transitions.reshape(-1, N_STATES).T  # (S, S*A)
    constraint = {"type": "eq", "fun": lambda d: flow @ d - (1 - gamma) * p0, "jac": lambda d: flow}
    result = minimize(
        negative_objective, flat_e, jac=True, constraints=[constraint], bounds=[(1e-12, 1.0)] * flat_e.size,
        method="SLSQP", options={"ftol": 1e-14, "maxiter": 1000},
    )  # fmt: skip
    assert result.success, result.message
    return result.x.reshape(d_e.shape), -result.fun


def tabular_advantage(nu: np.ndarray, reward: np.ndarray, transitions: np.ndarray, gamma: float) -> np.ndarray:
    """A_nu(s, a) = r(s, a) + gamma (T nu)(s, a) - nu(s): (S, A)."""
    return reward + gamma * transitions @ nu - nu[:, None]


def eq16(
    nu: np.ndarray, reward: np.ndarray, d_u: np.ndarray, transitions: np.ndarray, p0: np.ndarray, gamma: float, alpha: float
):
    """L(w*_nu, nu; r), Eq. 16, with exact expectations."""
    adv = tabular_advantage(nu, reward, transitions, gamma)
    return (1 - gamma) * p0 @ nu + (1 + alpha) * np.sum(d_u * np.exp(adv / (1 + alpha) - 1))


def eq17(
    nu: np.ndarray, reward: np.ndarray, d_u: np.ndarray, transitions: np.ndarray, p0: np.ndarray, gamma: float, alpha: float
):
    """L~(nu; r), Eq. 17, with exact expectations."""
    scaled = tabular_advantage(nu, reward, transitions, gamma) / (1 + alpha)
    top = scaled.max()
    return (1 - gamma) * p0 @ nu + (1 + alpha) * (top + np.log(np.sum(d_u * np.exp(scaled - top))))


def normalised_weights(adv: np.ndarray, d_u: np.ndarray, alpha: float) -> np.ndarray:
    """exp(A / (1 + alpha)) scaled to E_{d^U}[w] = 1, the estimate of d*/d^U (section 3.4)."""
    w = np.exp((adv - adv.max()) / (1 + alpha))
    return w / np.sum(d_u * w)


@pytest.mark.parametrize("gamma, alpha", [(0.99, 0.05), (GAMMA, ALPHA)])
def test_proposition_1_and_corollary_1(gamma: float, alpha: float) -> None:
    """min Eq. 16 = min Eq. 17 = max of the primal (Eqs. 5-7), and exp(A/(1+alpha)) of Eq. 17's argmin is d*/d^U."""
    mdp = tabular_mdp()
    d_e = occupancy(mdp["T"], mdp["p0"], mdp["pi_expert"], gamma)
    d_u = 0.4 * d_e + 0.6 * occupancy(mdp["T"], mdp["p0"], mdp["pi_worse"], gamma)
    d_star, primal_value = solve_primal(d_e, d_u, mdp["T"], mdp["p0"], gamma, alpha)
    args = (np.log(d_e / d_u), d_u, mdp["T"], mdp["p0"], gamma, alpha)
    min16 = minimize(eq16, np.zeros(N_STATES), args=args, method="BFGS", options={"gtol": 1e-10})
    min17 = minimize(eq17, np.zeros(N_STATES), args=args, method="BFGS", options={"gtol": 1e-10})
    print(f"gamma={gamma} alpha={alpha}: primal {primal_value:.8f}, min Eq.16 {min16.fun:.8f}, min Eq.17 {min17.fun:.8f}")
    assert min16.fun == pytest.approx(primal_value, abs=1e-6)
    assert min17.fun == pytest.approx(primal_value, abs=1e-6)
    # Eq. 17 is invariant to nu + c (Lemma 2); Eq. 16 is not, and its argmin is Eq. 17's shifted (Corollary 1).
    assert eq17(min17.x + 3.0, *args) == pytest.approx(min17.fun, abs=1e-9)
    assert eq16(min17.x + 3.0, *args) > min16.fun + 1e-3
    adv = tabular_advantage(min17.x, np.log(d_e / d_u), mdp["T"], gamma)
    np.testing.assert_allclose(normalised_weights(adv, d_u, alpha), d_star / d_u, atol=1e-4)


# ---------------------------------------------------------------------------------------------- tabular DemoDICE


class TabularEnv(gym.Env):
    """The tabular MDP with one-hot Box observations and a Box action decoded to the nearest discrete action."""

    def __init__(self, mdp: dict[str, np.ndarray]) -> None:
        self.mdp = mdp
        self.observation_space = gym.spaces.Box(0.0, 1.0, (N_STATES,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (CORNERS.shape[1],), np.float32)
        self.state = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state = int(self.np_random.choice(N_STATES, p=self.mdp["p0"]))
        return np.eye(N_STATES, dtype=np.float32)[self.state], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        discrete = int(np.argmin(np.square(np.tanh(CORNERS) - action).sum(axis=1)))
        self.state = int(self.np_random.choice(N_STATES, p=self.mdp["T"][self.state, discrete]))
        return np.eye(N_STATES, dtype=np.float32)[self.state], 0.0, False, False, {}


def rounded(total: int, probabilities: np.ndarray) -> np.ndarray:
    """Integer counts summing to ``total`` closest to total * probabilities (largest remainder)."""
    exact = total * probabilities.ravel()
    counts = np.floor(exact).astype(int)
    counts[np.argsort(counts - exact)[: total - counts.sum()]] += 1
    return counts.reshape(probabilities.shape)


def stratified_arrays(mdp: dict[str, np.ndarray], d: np.ndarray, n: int, n_initial: int, source: int) -> dict[str, np.ndarray]:
    """n transitions whose (s, a, s') counts match d(s, a) T(s'|s, a) up to rounding, and n_initial states from p0."""
    rows = [
        (s, a, s_next)
        for (s, a), count in np.ndenumerate(rounded(n, d))
        for s_next, repeat in enumerate(rounded(count, mdp["T"][s, a]))
        for _ in range(repeat)
    ]
    s, a, s_next = np.array(rows).T
    eye = np.eye(N_STATES, dtype=np.float32)
    return {
        "observations": eye[s],
        "actions": np.tanh(CORNERS[a]).astype(np.float32),
        "next_observations": eye[s_next],
        "initial_observations": eye[np.repeat(np.arange(N_STATES), rounded(n_initial, mdp["p0"]))],
        "source": np.full(len(rows), source),
    }


def empirical_mdp(expert: dict[str, np.ndarray], union: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """d^E, d^U, T and p0 exactly as the sampled batches see them (the MLE MDP of the data)."""

    def counts(data: dict[str, np.ndarray]) -> np.ndarray:
        a = np.argmin(np.square(data["actions"][:, None] - np.tanh(CORNERS)).sum(-1), axis=1)
        c = np.zeros((N_STATES, N_ACTIONS, N_STATES))
        np.add.at(c, (data["observations"].argmax(1), a, data["next_observations"].argmax(1)), 1)
        return c

    c_e, c_u = counts(expert), sum(counts(part) for part in union)
    initial = np.concatenate([part["initial_observations"] for part in union]).sum(0)
    return {
        "d_e": c_e.sum(2) / c_e.sum(),
        "d_u": c_u.sum(2) / c_u.sum(),
        "T": c_u / c_u.sum(2, keepdims=True),
        "p0": initial / initial.sum(),
    }


def tabular_estimates(model: DemoDICE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The model's r(s, a), nu(s) and its policy read as barycentric coordinates of the pre-tanh mean: (S, A), (S,), (S, A)."""
    policy = model.policy
    obs = policy.net_observation(th.eye(N_STATES))
    actions = th.as_tensor(np.tanh(CORNERS), dtype=th.float32)
    with th.no_grad():
        logits = policy.discriminator(obs.repeat_interleave(N_ACTIONS, 0), actions.repeat(N_STATES, 1))
        reward = discriminator_reward(logits).double().numpy().reshape(N_STATES, N_ACTIONS)
        nu = policy.nu(obs).double().numpy()
        mean = policy.actor.dist_params(obs)[0].double().numpy()
    coords = (mean - CORNERS[0]) / (CORNERS[1:] - CORNERS[0]).diagonal()  # triangle with axis-aligned legs
    return reward, nu, np.column_stack([1 - coords.sum(1), coords])


def test_demodice_recovers_tabular_optimum() -> None:
    """DemoDICE on one-hot samples of the tabular MDP: its weights approach d*/d^U and its policy pi* of Eqs. 5-7."""
    mdp = tabular_mdp()
    d_e = occupancy(mdp["T"], mdp["p0"], mdp["pi_expert"], GAMMA)
    d_worse = occupancy(mdp["T"], mdp["p0"], mdp["pi_worse"], GAMMA)
    expert = stratified_arrays(mdp, d_e, 3000, 300, SOURCE_EXPERT)
    imperfect_parts = [
        stratified_arrays(mdp, d_e, 3000, 300, SOURCE_EXPERT),
        stratified_arrays(mdp, d_worse, 9000, 900, SOURCE_NON_EXPERT),
    ]
    imperfect = {key: np.concatenate([part[key] for part in imperfect_parts]) for key in expert}
    emp = empirical_mdp(expert, [expert, *imperfect_parts])
    d_star, _ = solve_primal(emp["d_e"], emp["d_u"], emp["T"], emp["p0"], GAMMA, ALPHA)
    pi_star = d_star / d_star.sum(1, keepdims=True)

    # Tabular r is exact without the Lipschitz penalty; c is pretrained then frozen so nu sees one fixed r.
    model = DemoDICE(
        "MlpPolicy", TabularEnv(mdp), expert, imperfect, alpha=ALPHA, gamma=GAMMA, batch_size=512, seed=0,
        learning_rate=lambda p: 3e-3 * min(1.0, 2 * p), critic_learning_rate=lambda p: 1e-2 * min(1.0, 2 * p),
        discriminator_learning_rate=3e-3, discriminator_gradient_penalty=0.0, pretrain_discriminator_steps=300,
        policy_kwargs={"net_arch": [32, 32]},
    ).learn(1000, log_interval=0)  # fmt: skip
    reward, nu, pi = tabular_estimates(model)
    w = normalised_weights(tabular_advantage(nu, reward, emp["T"], GAMMA), emp["d_u"], ALPHA)
    w_star = d_star / emp["d_u"]
    w_without_nu = normalised_weights(np.log(emp["d_e"] / emp["d_u"]), emp["d_u"], ALPHA)
    pi_union = emp["d_u"] / emp["d_u"].sum(1, keepdims=True)
    w_error, w_error_nu0 = np.abs(w - w_star).max(), np.abs(w_without_nu - w_star).max()
    tv, tv_union = (0.5 * np.abs(p - pi_star).sum(1).max() for p in (pi, pi_union))
    print(f"max|w - w*| = {w_error:.3f} (nu = 0: {w_error_nu0:.3f}); max_s TV(pi, pi*) = {tv:.3f} (BC on D^U: {tv_union:.3f})")
    assert w_error < 0.15 and w_error < 0.5 * w_error_nu0
    assert tv < 0.08 and tv < 0.25 * tv_union


# ---------------------------------------------------------------------------------------------- continuous task


class Recorder(KVWriter):
    """Keeps every dumped dict of logged values."""

    def __init__(self) -> None:
        self.dumps: list[dict[str, Any]] = []

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        self.dumps.append(dict(key_values))


def pendulum_task(datasets: dict[str, str]) -> tuple[Any, Any]:
    """D^E = 1 expert episode; D^I = 3 other expert episodes (labelled expert) and 30 random ones (labelled non-expert)."""
    expert = load_transitions(datasets["expert"], episode_indices=[0], source=SOURCE_EXPERT)
    imperfect_expert = load_transitions(datasets["expert"], episode_indices=[1, 2, 3], source=SOURCE_EXPERT)
    random = load_transitions(datasets["random"], source=SOURCE_NON_EXPERT)
    return expert, imperfect_expert.concatenate(random)


def test_weights_single_out_expert_transitions(pendulum_datasets: dict[str, str]) -> None:
    """On Pendulum with a union of 12% expert, 88% random transitions, expert transitions soon weigh far more."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, policy_kwargs={"net_arch": [32, 32]}, seed=0)
    recorder = Recorder()
    model.set_logger(Logger(None, [recorder]))
    model.learn(400, log_interval=100)
    ratios = [dump["train/w_expert_ratio"] for dump in recorder.dumps]
    print("w_expert_ratio every 100 updates:", [f"{ratio:.2f}" for ratio in ratios])
    assert len(ratios) == 4 and ratios[-1] > 2.5 and ratios[-1] > ratios[0]
    last = recorder.dumps[-1]
    assert last["train/discriminator_accuracy"] > 0.6
    assert 0 < last["train/w_entropy"] < 1 and last["train/w_max"] > 1


def test_non_finite_value_names_the_term(pendulum_datasets: dict[str, str]) -> None:
    """A NaN in nu stops learning with an error naming the nu loss, not later terms."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, policy_kwargs={"net_arch": [8]}, seed=0)
    with th.no_grad():
        model.policy.nu.net[0].weight.fill_(float("nan"))
    with pytest.raises(NonFiniteError, match="'train/nu_loss' at step 1"):
        model.learn(4, log_interval=2)


# ---------------------------------------------------------------------------------------------- formulas


def test_nu_loss_and_advantage_match_eq_17() -> None:
    """Eq. 17 on a hand-made batch; a terminal transition does not bootstrap; a constant shift of nu changes nothing."""
    reward = th.tensor([0.5, -1.0, 2.0, 0.0])
    nu, next_nu = th.tensor([1.0, 2.0, -1.0, 0.5]), th.tensor([0.0, 1.0, 3.0, -2.0])
    terminations = th.tensor([0.0, 0.0, 1.0, 0.0])
    initial_nu = th.tensor([0.3, -0.7])
    gamma, alpha = 0.9, 0.25
    adv = advantage(reward, nu, next_nu, terminations, gamma)
    expected_adv = [0.5 + 0.0 - 1.0, -1.0 + 0.9 - 2.0, 2.0 + 1.0, 0.0 - 1.8 - 0.5]
    np.testing.assert_allclose(adv.numpy(), expected_adv, rtol=1e-6)
    initial_term, log_term = nu_loss_terms(initial_nu, adv, alpha, gamma)
    assert initial_term.item() == pytest.approx(0.1 * (-0.2))
    assert log_term.item() == pytest.approx(1.25 * math.log(np.mean(np.exp(np.array(expected_adv) / 1.25))), rel=1e-6)
    open_ended = th.zeros(4)
    shifted = nu_loss_terms(initial_nu + 5.0, advantage(reward, nu + 5.0, next_nu + 5.0, open_ended, gamma), alpha, gamma)
    unshifted = nu_loss_terms(initial_nu, advantage(reward, nu, next_nu, open_ended, gamma), alpha, gamma)
    assert sum(shifted).item() == pytest.approx(sum(unshifted).item(), abs=1e-5)


def test_actor_loss_is_self_normalised_weighted_bc() -> None:
    """Eq. 20: w = exp(A/(1+alpha)) normalised to mean 1, detached; loss = -mean(w log pi)."""
    adv = th.tensor([0.0, 1.0, -2.0, 3.0], requires_grad=True)
    log_prob = th.tensor([-1.0, -0.5, -3.0, -0.2], requires_grad=True)
    loss, weights = actor_loss(log_prob, adv, alpha=1.0)
    raw = np.exp(np.array([0.0, 1.0, -2.0, 3.0]) / 2.0)
    expected_w = raw / raw.mean()
    np.testing.assert_allclose(weights.detach().numpy(), expected_w, rtol=1e-6)
    assert loss.item() == pytest.approx(-np.mean(expected_w * np.array([-1.0, -0.5, -3.0, -0.2])), rel=1e-6)
    loss.backward()
    assert adv.grad is None  # no gradient into nu through the weights
    np.testing.assert_allclose(log_prob.grad.numpy(), -expected_w / 4, rtol=1e-6)


def test_discriminator_objective_matches_eq_13_and_its_penalty() -> None:
    """Eq. 13's cross-entropy plus coef * (||grad_x r|| - 1)^2; with every input equal the interpolations are fixed."""
    direction = th.tensor([0.6, -0.8, 2.0])
    point = th.tensor([[0.5, 1.0, 0.25]])

    def logit_fn(x: th.Tensor) -> th.Tensor:
        return x @ direction

    inputs = point.repeat(4, 1)
    terms = discriminator_objective(logit_fn, inputs, inputs, grad_penalty_coef=10.0)
    logit = float(point @ direction)
    c = 1 / (1 + math.exp(-logit))
    assert terms.cross_entropy.item() == pytest.approx(-math.log(c) - math.log(1 - c), rel=1e-5)
    assert terms.loss.item() == pytest.approx(terms.cross_entropy.item() + 10.0 * terms.grad_penalty.item())
    eps = 1e-3  # r = -log(1/(c + eps) - 1 + eps); dr/dlogit = c(1 - c) / (c + eps)^2 / (1/(c + eps) - 1 + eps)
    slope = c * (1 - c) / (c + eps) ** 2 / (1 / (c + eps) - 1 + eps)
    assert terms.grad_penalty.item() == pytest.approx((slope * float(direction.norm()) - 1) ** 2, rel=1e-4)
    plain = discriminator_objective(logit_fn, inputs, inputs, grad_penalty_coef=0.0)
    assert plain.loss.item() == pytest.approx(discriminator_loss(terms.expert_logits, terms.union_logits).item())


def test_weight_source_sums() -> None:
    """Sums and counts of weights by source label; unknown labels count in neither class."""
    sums = weight_source_sums(th.tensor([1.0, 2.0, 3.0, 4.0]), th.tensor([SOURCE_EXPERT, 0, SOURCE_EXPERT, -1], dtype=th.int8))
    assert sums.tolist() == [4.0, 2.0, 2.0, 1.0]


# ---------------------------------------------------------------------------------------------- the SB3 contract


def test_defaults_are_table_1(pendulum_datasets: dict[str, str]) -> None:
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect)
    assert (model.alpha, model.gamma, model.batch_size, model.absorbing) == (0.05, 0.99, 256, True)
    assert (model.discriminator_gradient_penalty, model.nu_gradient_penalty, model.pretrain_discriminator_steps) == (
        10,
        1e-4,
        0,
    )
    lrs = {name: getattr(model, f"{name}_optimizer").param_groups[0]["lr"] for name in ("actor", "nu", "discriminator")}
    assert lrs == {"actor": 3e-5, "nu": 3e-4, "discriminator": 3e-4}
    assert model.policy.net_arch == {"pi": [256, 256], "nu": [256, 256], "disc": [256, 256]}
    assert not model.policy.state_dependent_std and model.expert_bc_coef == 0
    assert model.episode_split_every == 0  # the paper's Eq. 20 on every union row
    assert model.policy.net_obs_dim == 4  # Pendulum's 3 features and the absorbing flag


def test_official_code_variant_runs(pendulum_datasets: dict[str, str]) -> None:
    """The official code's settings are reachable by arguments; without absorbing states there is no flag column."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE(
        "MlpPolicy", "Pendulum-v1", expert, imperfect, batch_size=512, discriminator_gradient_penalty=0.1, alpha=0.0,
        absorbing=False, learning_rate=3e-4, policy_kwargs={"net_arch": [8]},
    ).learn(2, log_interval=0)  # fmt: skip
    assert model.union_buffer.observations.shape[1] == model.policy.net_obs_dim == 3
    assert model.actor_optimizer.param_groups[0]["lr"] == 3e-4


def test_pretraining_then_frozen_discriminator_and_save_load(pendulum_datasets: dict[str, str], tmp_path: Any) -> None:
    """The first K updates train only c; later ones leave c alone. Per-network lr schedules survive save/load."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE(
        "MlpPolicy", "Pendulum-v1", expert, imperfect, pretrain_discriminator_steps=3, batch_size=32,
        critic_learning_rate=lambda progress: 1e-3 * progress, discriminator_learning_rate=2e-3,
        policy_kwargs={"net_arch": {"pi": [16], "nu": [8, 8], "disc": [4]}},
    )  # fmt: skip
    assert [m.out_features for m in model.policy.nu.net if isinstance(m, th.nn.Linear)] == [8, 8, 1]
    assert [m.out_features for m in model.policy.discriminator.net if isinstance(m, th.nn.Linear)] == [4, 1]

    def snapshot() -> dict[str, list[th.Tensor]]:
        nets = {"actor": model.policy.actor, "nu": model.policy.nu, "disc": model.policy.discriminator}
        return {name: [p.detach().clone() for p in net.parameters()] for name, net in nets.items()}

    def changed(before: dict[str, list[th.Tensor]]) -> dict[str, bool]:
        after = snapshot()
        return {name: any(not th.equal(a, b) for a, b in zip(before[name], after[name], strict=True)) for name in before}

    start = snapshot()
    model.learn(3, log_interval=0)
    assert changed(start) == {"actor": False, "nu": False, "disc": True}
    pretrained = snapshot()
    model.learn(4, log_interval=0, reset_num_timesteps=False)
    assert changed(pretrained) == {"actor": True, "nu": True, "disc": False}
    assert model.nu_optimizer.param_groups[0]["lr"] == pytest.approx(1e-3 * (1 - 6 / 7))

    model.save(tmp_path / "demodice")
    loaded = DemoDICE.load(tmp_path / "demodice")
    assert loaded.nu_lr_schedule(0.5) == pytest.approx(5e-4) and loaded.discriminator_lr_schedule(0.1) == 2e-3
    for name in ("actor", "nu", "discriminator"):
        state, saved = getattr(loaded, f"{name}_optimizer").state_dict(), getattr(model, f"{name}_optimizer").state_dict()
        assert state["param_groups"][0]["lr"] == saved["param_groups"][0]["lr"]
    obs = np.zeros((2, 3), dtype=np.float32)
    np.testing.assert_allclose(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert loaded._n_updates == 7


def test_fused_nu_pass_has_the_gradient_of_the_plain_statement(pendulum_datasets: dict[str, str]) -> None:
    """One nu pass over union and interpolated states gives the gradient of separate passes and penalties."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    model = DemoDICE(
        "MlpPolicy", "Pendulum-v1", expert, imperfect, nu_gradient_penalty=1.0, batch_size=16, policy_kwargs={"net_arch": [8]}
    )
    model._prepare_buffers()
    model._log_values = defaultdict(list)
    nu, params = model.policy.nu, list(model.policy.nu.parameters())
    e, u = model.expert_buffer.sample(16), model.union_buffer.sample(16)
    reward = th.randn(16)
    model.rng.manual_seed(1)
    fused = th.autograd.grad(model._nu_loss(e, u, reward)[0], params)
    model.rng.manual_seed(1)
    points = [
        u.observations,
        interpolate(e.observations, u.observations, model.rng),
        interpolate(e.next_observations, u.next_observations, model.rng),
    ]
    initial = model.union_buffer.sample_initial(16)
    adv = advantage(reward, nu(u.observations), nu(u.next_observations), u.terminations, model.gamma)
    penalty = th.stack([gradient_penalty(nu, x, target=0.0, squared_norm=True) for x in points]).mean()
    plain = th.autograd.grad(sum(nu_loss_terms(nu(initial), adv, model.alpha, model.gamma)) + penalty, params)
    for a, b in zip(fused, plain, strict=True):
        th.testing.assert_close(a, b)


# ---------------------------------------------------------------------------------------------- absorbing state


def terminal_episodes(data: Any) -> Any:
    """The same transitions with each episode's last one terminal (as if every episode had failed)."""
    last = np.r_[data.episode_ids[1:] != data.episode_ids[:-1], True]
    return dataclasses.replace(data, terminations=last, truncations=np.zeros_like(last))


def whole_union(model: DemoDICE) -> TransitionBatch:
    b = model.union_buffer
    return TransitionBatch(b.observations, b.actions, b.next_observations, b.terminations, b.source)


def test_absorbing_log_ratio() -> None:
    assert absorbing_log_ratio(th.tensor([False, False]), th.tensor([True, False, False, False])) == -math.inf
    assert absorbing_log_ratio(th.tensor([True, False]), th.tensor([True, False, False, False])) == pytest.approx(math.log(2))
    assert math.isnan(absorbing_log_ratio(th.tensor([True]), th.tensor([False, False])))


def test_exact_absorbing_reward_gives_no_weight_to_falling_when_the_expert_never_falls(
    pendulum_datasets: dict[str, str],
) -> None:
    """D^E never terminates, so d^E(absorbing) = 0: every transition into the absorbing state gets advantage -inf
    (weight 0) and training stays finite; with absorbing_reward="discriminator" they keep c's reward."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    random_part = imperfect.source == SOURCE_NON_EXPERT
    assert random_part.any() and not random_part.all()
    imperfect = terminal_episodes(imperfect)
    imperfect = dataclasses.replace(imperfect, terminations=imperfect.terminations & random_part)
    kwargs = {"policy_kwargs": {"net_arch": [8]}, "batch_size": 64, "seed": 0}
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **kwargs).learn(20, log_interval=10)
    assert model._absorbing_log_ratio == -math.inf
    union = whole_union(model)
    into_absorbing = union.next_observations[:, -1] > 0.5
    assert into_absorbing.sum() == 2 * imperfect.terminations.sum()  # the terminal transitions and the absorbing loops
    model._log_values = defaultdict(list)
    with th.no_grad():
        logits = model.policy.discriminator(union.observations, union.actions)
    reward, mask = model._reward(union, logits)
    _, adv = model._nu_loss(model.expert_buffer.sample(len(union.observations)), union, reward, mask)
    adv = adv.detach()
    _, weights = actor_loss(th.zeros_like(adv), adv, model.alpha)
    assert th.equal(mask, into_absorbing)
    assert th.isneginf(adv[into_absorbing]).all() and th.isfinite(adv[~into_absorbing]).all()
    assert (weights[into_absorbing] == 0).all() and (weights[~into_absorbing] > 0).all()
    official = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, absorbing_reward="discriminator", **kwargs)
    official._prepare_buffers()
    reward, mask = official._reward(union, logits)
    assert mask is None and th.equal(reward, discriminator_reward(logits))


def test_exact_absorbing_reward_when_the_expert_also_terminates(pendulum_datasets: dict[str, str]) -> None:
    """Both sets reach the absorbing state: its reward is the log ratio of its frequencies, elsewhere c's reward."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    expert, imperfect = terminal_episodes(expert), terminal_episodes(imperfect)
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, policy_kwargs={"net_arch": [8]})
    model._prepare_buffers()
    p_expert = 1 / (len(expert) + 1)  # one episode: one absorbing row appended
    n_union = len(expert) + len(imperfect)
    k_union = expert.terminations.sum() + imperfect.terminations.sum()
    assert model._absorbing_log_ratio == pytest.approx(math.log(p_expert / (k_union / (n_union + k_union))), rel=1e-5)
    union = whole_union(model)
    logits = th.zeros(len(union.observations))
    reward, mask = model._reward(union, logits)
    absorbing = union.observations[:, -1] > 0.5
    assert mask is None and absorbing.sum() == k_union
    assert th.allclose(reward[absorbing], th.tensor(model._absorbing_log_ratio))
    assert th.equal(reward[~absorbing], discriminator_reward(logits)[~absorbing])


def test_absorbing_reward_is_checked(pendulum_datasets: dict[str, str]) -> None:
    expert, imperfect = pendulum_task(pendulum_datasets)
    with pytest.raises(ValueError, match="absorbing_reward must be one of"):
        DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, absorbing_reward="zero")


def test_scaled_discriminator_action_input(pendulum_datasets: dict[str, str], tmp_path: Any) -> None:
    """``discriminator_action_input="scaled"``: c sees a / std_{D^I}(a); the paper's "raw" input is the default."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    kwargs: dict[str, Any] = {"batch_size": 16, "policy_kwargs": {"net_arch": [8]}, "seed": 0}
    raw = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **kwargs)
    assert th.equal(raw.policy.discriminator.action_scale, th.ones(1))
    scaled = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, discriminator_action_input="scaled", **kwargs)
    actions = np.clip(imperfect.actions / 2.0, -1 + 1e-5, 1 - 1e-5)  # Pendulum's box is [-2, 2]
    np.testing.assert_allclose(scaled.policy.discriminator.action_scale.numpy(), actions.std(axis=0) + 1e-3, rtol=1e-5)
    obs, act = th.randn(4, scaled.policy.net_obs_dim), th.rand(4, 1) * 2 - 1
    disc = scaled.policy.discriminator
    np.testing.assert_allclose(
        disc(obs, act).detach().numpy(), disc.net(th.cat([obs, act / disc.action_scale], 1)).squeeze(-1).detach().numpy()
    )
    scaled.learn(3, log_interval=0)
    scaled.save(tmp_path / "scaled")
    # the scale is not saved: a load with data recomputes it, a load for prediction does not need it
    resumed = DemoDICE.load(tmp_path / "scaled", env="Pendulum-v1", expert_data=expert, imperfect_data=imperfect)
    assert th.equal(resumed.policy.discriminator.action_scale, disc.action_scale)
    with pytest.raises(ValueError, match="discriminator_action_input must be one of"):
        DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, discriminator_action_input="std")


def test_expert_bc_term_adds_bc_on_the_expert_batch(pendulum_datasets: dict[str, str]) -> None:
    """``expert_bc_coef``: the actor loss is Eq. 20 plus coef times BC's loss on the expert batch, its gradient too."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    kwargs: dict[str, Any] = {"batch_size": 32, "policy_kwargs": {"net_arch": [8]}, "seed": 0}
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, expert_bc_coef=2.5, **kwargs)
    model.learn(2, log_interval=0)  # buffers set up
    expert_batch, union = model.expert_buffer.sample(32), model.union_buffer.sample(32)
    adv = th.randn(32)
    actor = model.policy.actor

    def gradient(loss: th.Tensor) -> th.Tensor:
        return th.cat([g.flatten() for g in th.autograd.grad(loss, list(actor.parameters()), retain_graph=True)])

    eq20, _ = actor_loss(actor.log_prob(union.observations, union.actions), adv, model.alpha)
    nll = -actor.log_prob(expert_batch.observations, expert_batch.actions).mean()
    loss = model._actor_loss(expert_batch, union, adv)
    th.testing.assert_close(loss, eq20 + 2.5 * nll)
    th.testing.assert_close(gradient(loss), gradient(eq20) + 2.5 * gradient(nll))
    assert gradient(nll).abs().max() > 1e-4  # the term moves the actor
    th.testing.assert_close(model._log_values["train/expert_nll"][-1], nll.detach())
    with pytest.raises(ValueError, match="expert_bc_coef must be >= 0"):
        DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, expert_bc_coef=-1.0)


def test_split_episodes_keeps_the_upper_group_of_episode_means() -> None:
    """Otsu's rule on episode-mean scores, rows counted: the upper group kept, -inf rows left out of a mean, ids any."""
    ids = np.array([7, 7, 7, 3, 3, 9, 9, 9, 9, 5])
    scores = np.array([1.0, 2.0, 1.5, -3.0, -np.inf, -2.5, -3.5, -3.0, -3.0, -np.inf])
    kept = split_episodes(scores, ids)
    assert kept.tolist() == [True] * 3 + [False] * 7  # episode 5 has no finite row: never kept
    # counted by rows: one long episode at 0 sides with the short one at 0.2 against a short one at -10
    kept = split_episodes(np.r_[np.zeros(50), [0.2], [-10.0]], np.r_[np.zeros(50, int), [1], [2]])
    assert kept.tolist() == [True] * 51 + [False]
    assert split_episodes(np.zeros(4), np.array([0, 0, 1, 1])).all()  # one mean: nothing to split


def test_episode_split_option_masks_the_lower_episodes(pendulum_datasets: dict[str, str]) -> None:
    """episode_split_every=N: a split at the first actor update and every N after, the actor's weights 0 off it."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    kwargs: dict[str, Any] = {"policy_kwargs": {"net_arch": [32, 32]}, "seed": 0, "batch_size": 64}
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=3, **kwargs)
    splits = []
    original = model._split
    model._split = lambda: (splits.append(model._n_updates), original())[1]  # type: ignore[method-assign]
    model.learn(7)
    assert splits == [0, 3, 6]
    kept = model._kept_rows
    assert kept is not None and kept.shape == (len(model.union_buffer),) and 0 < int(kept.sum()) < len(kept)
    episodes = model.union_buffer.episode_ids
    assert all(len(set(kept[episodes == e].tolist())) == 1 for e in np.unique(episodes))  # whole episodes
    batch = model.union_buffer.rows(th.arange(64))
    adv = th.linspace(-1.0, 1.0, 64)
    mask = th.arange(64) % 2 == 0
    model._actor_loss(batch, batch, adv, mask)
    log_prob = model.policy.actor.log_prob(batch.observations, batch.actions)
    expected, _ = actor_loss(log_prob, th.where(mask, adv, -math.inf), model.alpha)
    assert th.isclose(model._log_values["train/actor_loss"][-1], expected)
    # a batch with no kept row keeps Eq. 20's weights
    model._actor_loss(batch, batch, adv, th.zeros(64, dtype=th.bool))
    assert th.isclose(model._log_values["train/actor_loss"][-1], actor_loss(log_prob, adv, model.alpha)[0])
    # so does one whose kept rows all weigh 0 (rows into the absorbing state, adv -inf): a finite loss, not NaN
    into_absorbing = th.where(mask, -math.inf, adv)
    model._actor_loss(batch, batch, into_absorbing, mask)
    expected, _ = actor_loss(log_prob, into_absorbing, model.alpha)
    assert th.isfinite(expected) and th.isclose(model._log_values["train/actor_loss"][-1], expected)
    with pytest.raises(ValueError, match="episode_split_every must be an int >= 0"):
        DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=-1)
    with pytest.raises(ValueError, match="episode_split_every must be an int >= 0"):
        DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=True)


def test_episode_split_warmup_delays_the_first_split(pendulum_datasets: dict[str, str]) -> None:
    """episode_split_warmup=W: Eq. 20 on every row for W actor updates (the paper's run exactly), then splits at W,
    W + N, ...; a W > 0 without the split, or not a count, is refused."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    kwargs: dict[str, Any] = {"policy_kwargs": {"net_arch": [32, 32]}, "seed": 0, "batch_size": 64}
    paper = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **kwargs).learn(4)
    model = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=3, episode_split_warmup=4, **kwargs)
    splits = []
    original = model._split
    model._split = lambda: (splits.append(model._n_updates), original())[1]  # type: ignore[method-assign]
    model.learn(4)
    assert splits == [] and model._kept_rows is None
    for a, b in zip(paper.policy.parameters(), model.policy.parameters(), strict=True):
        assert th.equal(a, b)
    model.learn(6, reset_num_timesteps=False)
    assert splits == [4, 7] and model._kept_rows is not None and 0 < int(model._kept_rows.sum()) < len(model._kept_rows)
    for bad in ({"episode_split_warmup": 5}, {"episode_split_every": 3, "episode_split_warmup": -1},
                {"episode_split_every": 3, "episode_split_warmup": True}):  # fmt: skip
        with pytest.raises(ValueError, match="episode_split_warmup must be an int >= 0, and above 0 only with"):
            DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **bad)


def test_episode_split_keeping_only_weightless_rows_is_the_paper(pendulum_datasets: dict[str, str]) -> None:
    """A batch whose kept rows all weigh 0 (transitions into the absorbing state, adv -inf) keeps Eq. 20's weights,
    alone and batched: kept rows that are only such rows train as the paper does, with finite losses."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    random_part = imperfect.source == SOURCE_NON_EXPERT
    imperfect = terminal_episodes(imperfect)
    imperfect = dataclasses.replace(imperfect, terminations=imperfect.terminations & random_part)
    kwargs: dict[str, Any] = {"policy_kwargs": {"net_arch": [8]}, "batch_size": 64, "seed": 0}

    def keep_weightless(model: DemoDICE) -> None:
        model._kept_rows = th.isneginf(model.union_scores())
        assert 0 < int(model._kept_rows.sum()) < len(model._kept_rows)

    paper = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **kwargs).learn(10)
    split = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=4, **kwargs)
    split._split = lambda: keep_weightless(split)  # type: ignore[method-assign]
    split.learn(10)
    for a, b in zip(paper.policy.parameters(), split.policy.parameters(), strict=True):
        assert th.equal(a, b)
    original = BatchedDemoDICE._split

    def batched_split(update: BatchedDemoDICE, records: Any, chunk: int = 65_536) -> None:
        for model in update.models:
            keep_weightless(model)
        update._gather_kept()

    BatchedDemoDICE._split = batched_split  # type: ignore[method-assign]
    try:
        kwargs.pop("seed")
        runs = train_members(DemoDICE, "MlpPolicy", "Pendulum-v1", expert, imperfect, seeds=[0, 1], episode_split_every=4,
                             **kwargs).learn(10)  # fmt: skip
    finally:
        BatchedDemoDICE._split = original  # type: ignore[method-assign]
    assert not runs.errors
    for a, b in zip(paper.policy.parameters(), runs[0].policy.parameters(), strict=True):
        th.testing.assert_close(a, b, rtol=0, atol=2e-6)


def test_episode_split_off_is_the_paper(pendulum_datasets: dict[str, str]) -> None:
    """episode_split_every=0 draws and trains exactly as before the option existed: the same parameters as a model
    whose split keeps every row."""
    expert, imperfect = pendulum_task(pendulum_datasets)
    kwargs: dict[str, Any] = {"policy_kwargs": {"net_arch": [32, 32]}, "seed": 0, "batch_size": 64}
    paper = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, **kwargs).learn(5)
    keep_all = DemoDICE("MlpPolicy", "Pendulum-v1", expert, imperfect, episode_split_every=2, **kwargs)
    keep_all._split = lambda: setattr(  # type: ignore[method-assign]
        keep_all, "_kept_rows", th.ones(len(keep_all.union_buffer), dtype=th.bool)
    )
    keep_all.learn(5)
    for a, b in zip(paper.policy.parameters(), keep_all.policy.parameters(), strict=True):
        assert th.equal(a, b)
