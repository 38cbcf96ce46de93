# BC(beta) in rl-zoo's schema: `sb3-demodice train --algo bc --env <id> [--task M3] [-params beta:0.25]`.
# Data keys, evaluation flags and `normalize:`: see demodice.yml.
#
# The paper's five settings beta in {1, 0.75, 0.5, 0.25, 0} are not five entries: rl-zoo keys entries by env id.
# Each entry carries beta 0.5 and the five settings are overrides of it, on the command line (-params beta:0.25)
# or as sweep entries: `sb3-demodice sweep --algos bc@beta=1,bc@beta=0.75,bc@beta=0.5,bc@beta=0.25,bc@beta=0 ...`
# (each entry is its own line in plots and tables).
#
# Measured on the shared 2-core CPU (load ~5, one torch thread): 166 steps/s at net_arch [32], 122 at [64, 64] on
# Pendulum-v1 (131 on InvertedPendulum-v5, 110 on Reacher-v5 at [64, 64]); 30k steps is ~4 min. Learning rate 3e-4, as DemoDICE's actor, so the two differ only by the weights.

# The paper's setting: 1e6 iterations, 256-256 policy, batch 256.
default:
  n_timesteps: 1000000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[256, 256])"

Pendulum-v1:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"

InvertedPendulum-v5:
  n_timesteps: 20000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"

Reacher-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"

# The paper's env (17-d observations, 6-d actions, 1000-step episodes, no early end): same local budget.
HalfCheetah-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"

# Box2D (the box2d extra), scripted expert, episodes end on landing or crashing: the small envs' budget.
LunarLanderContinuous-v3:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"

# MuJoCo, SAC expert ([64, 64], 40k steps), episodes of up to 1000 steps: the small envs' budget.
InvertedDoublePendulum-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  beta: 0.5
  learning_rate: 3.0e-4
  batch_size: 256
  policy_kwargs: "dict(net_arch=[64, 64])"
