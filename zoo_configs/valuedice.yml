# ValueDICE (offline: all demonstrations, D^E and D^I, in place of the replay buffer), rl-zoo's schema:
# `sb3-demodice train --algo valuedice --env <id> [--task M3]`. Data keys, evaluation flags and `normalize:`:
# see demodice.yml. Observations are normalised with expert statistics, as the official code does.
#
# Measured on the shared 2-core CPU (load ~5, one torch thread): 57 steps/s at net_arch [32], 38 at [64, 64]
# (the gradient penalty on nu dominates), so 30k steps is ~13 min. The official actor learning rate 1e-5 is kept
# at full budget; the local entries use 1e-4 so the actor moves within 30k steps.

# The official code's hyperparameters (the paper gives none of its own for ValueDICE).
default:
  n_timesteps: 1000000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-5
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[256, 256])"

Pendulum-v1:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

InvertedPendulum-v5:
  n_timesteps: 20000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

Reacher-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# The paper's env (17-d observations, 6-d actions, 1000-step episodes, no early end): same local budget.
HalfCheetah-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# Box2D (the box2d extra), scripted expert, episodes end on landing or crashing: the small envs' budget.
LunarLanderContinuous-v3:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"

# MuJoCo, SAC expert ([64, 64], 40k steps), episodes of up to 1000 steps: the small envs' budget.
InvertedDoublePendulum-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 1.0e-4
  nu_learning_rate: 1.0e-3
  batch_size: 256
  gamma: 0.99
  replay_regularization: 0.1
  nu_gradient_penalty: 10.0
  actor_orthogonal_regularization: 1.0e-4
  policy_kwargs: "dict(net_arch=[64, 64])"
