# BCND (paper appendix E.1), rl-zoo's schema: `sb3-demodice train --algo bcnd --env <id> [--task M3]`.
# Data keys, evaluation flags and `normalize:`: see demodice.yml.
# n_timesteps counts gradient steps of all K policies over all M iterations and is an upper bound: BCND stops
# after M iterations of K * L steps. policy_steps (L) unset gives the paper's 500 * |D^k| / N. The paper reports the
# best of the M iterates: evaluate once per iteration with --eval-freq K*L (6000 for the Pendulum-v1 entry).
#
# Measured on the shared 2-core CPU (load ~5, one torch thread): ~280 steps/s at net_arch [32] and [64, 64];
# 30k steps is ~2 min. The local entries set L so that K * M * L = n_timesteps (5 * 5 * 1200 = 30k).

# The paper's setting: K=5 policies, M=5 iterations, batch 128, [100, 100] mean nets, zeta = 1e-4.
default:
  n_timesteps: 1000000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[100, 100])"

Pendulum-v1:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 1200
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

InvertedPendulum-v5:
  n_timesteps: 20000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 800
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

Reacher-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 1200
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# The paper's env (17-d observations, 6-d actions, 1000-step episodes, no early end): same local budget.
HalfCheetah-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 1200
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# Box2D (the box2d extra), scripted expert, episodes end on landing or crashing: the small envs' budget.
LunarLanderContinuous-v3:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 1200
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# MuJoCo, SAC expert ([64, 64], 40k steps), episodes of up to 1000 steps: the small envs' budget.
InvertedDoublePendulum-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  n_policies: 5
  n_iterations: 5
  policy_steps: 1200
  batch_size: 128
  learning_rate: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"
