# IQL in rl-zoo format: python -m sb3_bcql.train --algo iql --env Hopper-v5 [--dataset medium-replay]
#
# The entries and datasets are those of cql.yml (its header says how keys, --dataset and the local datasets
# work). Locomotion settings: CORL's IQL (expectile 0.7, beta 3, weight clip 100, learning rates 3e-4,
# cosine actor schedule, 2x256 nets, state normalisation, 1M gradient steps). CORL also scales the rewards by
# 1000 / (max - min) of the dataset's episode returns: `sb3_bcql.returns_reward_scale(dataset_id)` gives that
# number, to set as `reward_scale` with -params. One timestep is one gradient step.

# Shared settings (keys starting with "_" are templates, never selected).
_locomotion: &iql_locomotion
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  expectile: 0.7
  beta: 3.0
  max_weight: 100.0
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[256, 256])"

HalfCheetah-v5:
  <<: *iql_locomotion
  dataset: mujoco/halfcheetah/medium-v0

HalfCheetah-v5@medium-replay:
  <<: *iql_locomotion
  dataset: local/halfcheetah/medium-replay-v0

HalfCheetah-v5@medium-expert:
  <<: *iql_locomotion
  dataset: local/halfcheetah/medium-expert-v0

HalfCheetah-v5@expert:
  <<: *iql_locomotion
  dataset: mujoco/halfcheetah/expert-v0

Hopper-v5:
  <<: *iql_locomotion
  dataset: mujoco/hopper/medium-v0

Hopper-v5@medium-replay:
  <<: *iql_locomotion
  dataset: local/hopper/medium-replay-v0

Hopper-v5@medium-expert:
  <<: *iql_locomotion
  dataset: local/hopper/medium-expert-v0

Hopper-v5@expert:
  <<: *iql_locomotion
  dataset: mujoco/hopper/expert-v0

Walker2d-v5:
  <<: *iql_locomotion
  dataset: mujoco/walker2d/medium-v0

Walker2d-v5@medium-replay:
  <<: *iql_locomotion
  dataset: local/walker2d/medium-replay-v0

Walker2d-v5@medium-expert:
  <<: *iql_locomotion
  dataset: local/walker2d/medium-expert-v0

Walker2d-v5@expert:
  <<: *iql_locomotion
  dataset: mujoco/walker2d/expert-v0

# Small tasks that run in minutes on a CPU (build their data as cql.yml says).
_small: &iql_small
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  batch_size: 256
  expectile: 0.7
  beta: 3.0
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[64, 64])"

Pendulum-v1:
  <<: *iql_small
  dataset: local/pendulum/medium-v0

Pendulum-v1@random:
  <<: *iql_small
  dataset: local/pendulum/random-v0

InvertedPendulum-v5:
  <<: *iql_small
  n_timesteps: 3000
  dataset: local/invertedpendulum/random-v0

InvertedPendulum-v5@medium:
  <<: *iql_small
  dataset: local/invertedpendulum/medium-v0
