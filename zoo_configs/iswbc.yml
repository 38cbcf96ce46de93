# ISW-BC (Li et al. 2023) in rl-zoo's schema: `sb3-demodice train --algo iswbc --env <id> [--task M3]`.
# Data keys, evaluation flags and `normalize:`: see demodice.yml.
# The DemoDICE paper does not run ISW-BC: the defaults are DemoDICE's for the shared parts (discriminator
# learning rate 3e-4 and gradient penalty 10, batch 256, 256-256 nets), with the actor at 3e-4.
#
# Measured on the shared 2-core CPU (load ~5, one torch thread): 42 steps/s at net_arch [32], 28 at [64, 64] on
# Pendulum-v1 (the discriminator's gradient penalty dominates, as in DemoDICE), so 30k steps is ~12-18 min.

default:
  n_timesteps: 1000000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[256, 256])"

Pendulum-v1:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

InvertedPendulum-v5:
  n_timesteps: 20000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

Reacher-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

# The paper's env (17-d observations, 6-d actions, 1000-step episodes, no early end): same local budget.
HalfCheetah-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

# Box2D (the box2d extra), scripted expert, episodes end on landing or crashing: the small envs' budget.
LunarLanderContinuous-v3:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"

# MuJoCo, SAC expert ([64, 64], 40k steps), episodes of up to 1000 steps: the small envs' budget.
InvertedDoublePendulum-v5:
  n_timesteps: 30000
  policy: MlpPolicy
  task: M3
  learning_rate: 3.0e-4
  discriminator_learning_rate: 3.0e-4
  batch_size: 256
  discriminator_gradient_penalty: 10.0
  weight_threshold: 0.0
  policy_kwargs: "dict(net_arch=[64, 64])"
