# DemoDICE in rl-zoo's schema: `sb3-demodice train --algo demodice --env <id> [--task M3]`.
# Data keys (ours, not constructor arguments): `task:` + `task_kwargs:` (sb3_demodice.data.tasks.make_task), or
# explicit `expert_data:` / `imperfect_data:` Minari ids. `--task` on the command line replaces them.
# `normalize:` is refused: observation statistics come from the data (`normalize_observations: imperfect`).
# One timestep = one gradient step. Evaluation is a CLI flag (rl-zoo has no YAML key for it): the paper evaluates
# every 1e4 steps with 10 episodes; `train` evaluates 5 times per run, at most every 1e4 steps, unless --eval-freq.
#
# Local budgets were chosen by measurement on this project's 2-core shared CPU (load ~5, one torch thread):
#   DemoDICE 59 steps/s at net_arch [32], 35 at [64, 64] on Pendulum-v1, and at [64, 64] 32 on InvertedPendulum-v5,
#   37 on Reacher-v5 (data of their shapes): the observation size (3-10) barely matters;
#   a throwaway prototype at [64, 64] crossed normalized score 80 on Pendulum-v1 M-tasks by 20-25k updates.
#   So 30k steps at [64, 64] is ~8-14 min per run; the actor learning rate is the official code's 3e-4, since the
#   paper's 3e-5 reaches only ~30 in that budget (docs/design.md).

# The paper's hyperparameters (Table 1): 1e6 iterations, three 256-256 ReLU MLPs.
default:
  n_timesteps: 1000000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-5
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[256, 256])"

Pendulum-v1:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# 1000-step episodes that end early on failure: absorbing states matter here (on by default for DemoDICE).
InvertedPendulum-v5:
  n_timesteps: 20000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

Reacher-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# The paper's env (17-d observations, 6-d actions, 1000-step episodes, no early end): same local budget.
HalfCheetah-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# Box2D (the box2d extra), scripted expert, episodes end on landing or crashing: the small envs' budget.
LunarLanderContinuous-v3:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# MuJoCo, SAC expert ([64, 64], 40k steps), episodes of up to 1000 steps: the small envs' budget.
InvertedDoublePendulum-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  alpha: 0.05
  gamma: 0.99
  learning_rate: 3.0e-4
  critic_learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  nu_gradient_penalty: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"
