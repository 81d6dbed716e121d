# TD3+BC in rl-zoo format: python -m sb3_bcql.train --algo td3bc --env Hopper-v5 [--dataset medium-replay]
#
# The entries and datasets are those of cql.yml (its header says how keys, --dataset and the local datasets
# work). Locomotion settings: the paper's and CORL's TD3+BC (alpha 2.5, policy delay 2, target
# noise 0.2 clipped at 0.5, learning rates 3e-4, 2x256 nets, state normalisation, 1M gradient steps). One timestep is one gradient step.

# Shared settings (keys starting with "_" are templates, never selected).
_locomotion: &td3bc_locomotion
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  alpha: 2.5
  policy_delay: 2
  target_policy_noise: 0.2
  target_noise_clip: 0.5
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[256, 256])"

HalfCheetah-v5:
  <<: *td3bc_locomotion
  dataset: mujoco/halfcheetah/medium-v0

HalfCheetah-v5@medium-replay:
  <<: *td3bc_locomotion
  dataset: local/halfcheetah/medium-replay-v0

HalfCheetah-v5@medium-expert:
  <<: *td3bc_locomotion
  dataset: local/halfcheetah/medium-expert-v0

HalfCheetah-v5@expert:
  <<: *td3bc_locomotion
  dataset: mujoco/halfcheetah/expert-v0

Hopper-v5:
  <<: *td3bc_locomotion
  dataset: mujoco/hopper/medium-v0

Hopper-v5@medium-replay:
  <<: *td3bc_locomotion
  dataset: local/hopper/medium-replay-v0

Hopper-v5@medium-expert:
  <<: *td3bc_locomotion
  dataset: local/hopper/medium-expert-v0

Hopper-v5@expert:
  <<: *td3bc_locomotion
  dataset: mujoco/hopper/expert-v0

Walker2d-v5:
  <<: *td3bc_locomotion
  dataset: mujoco/walker2d/medium-v0

Walker2d-v5@medium-replay:
  <<: *td3bc_locomotion
  dataset: local/walker2d/medium-replay-v0

Walker2d-v5@medium-expert:
  <<: *td3bc_locomotion
  dataset: local/walker2d/medium-expert-v0

Walker2d-v5@expert:
  <<: *td3bc_locomotion
  dataset: mujoco/walker2d/expert-v0

# Small tasks that run in minutes on a CPU (build their data as cql.yml says).
_small: &td3bc_small
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  batch_size: 256
  alpha: 2.5
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[64, 64])"

Pendulum-v1:
  <<: *td3bc_small
  dataset: local/pendulum/medium-v0

Pendulum-v1@random:
  <<: *td3bc_small
  dataset: local/pendulum/random-v0

InvertedPendulum-v5:
  <<: *td3bc_small
  n_timesteps: 3000
  dataset: local/invertedpendulum/random-v0

InvertedPendulum-v5@medium:
  <<: *td3bc_small
  dataset: local/invertedpendulum/medium-v0
