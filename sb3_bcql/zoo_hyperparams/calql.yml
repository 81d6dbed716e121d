# Cal-QL in rl-zoo format: python -m sb3_bcql.train --algo calql --env Hopper-v5 [--dataset medium-replay]
#
# The entries and datasets are those of cql.yml (its header says how keys, --dataset and the local datasets
# work), with the same settings: CalQL takes every CQL setting, and Cal-QL's paper and CORL's port keep CQL's
# (CORL's Cal-QL configs: alpha 5 for AntMaze, 1 for Adroit, actor lr 1e-4, critic lr 3e-4). Cal-QL is meant to be
# fine-tuned online after the offline phase: add `finetune_timesteps` (env steps) to an entry or to -params,
# e.g. -params finetune_timesteps:100000 "finetune_kwargs:dict(offline_fraction=0.5)".
# One offline timestep is one gradient step.

# Shared settings (keys starting with "_" are templates, never selected).
_locomotion: &calql_locomotion
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  learning_rate: !!float 3e-4      # critics
  actor_learning_rate: !!float 3e-5
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  cql_alpha: 10.0
  cql_n_actions: 10
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[256, 256, 256])"

HalfCheetah-v5:
  <<: *calql_locomotion
  dataset: mujoco/halfcheetah/medium-v0

HalfCheetah-v5@medium-replay:
  <<: *calql_locomotion
  dataset: local/halfcheetah/medium-replay-v0

HalfCheetah-v5@medium-expert:
  <<: *calql_locomotion
  dataset: local/halfcheetah/medium-expert-v0

HalfCheetah-v5@expert:
  <<: *calql_locomotion
  dataset: mujoco/halfcheetah/expert-v0

Hopper-v5:
  <<: *calql_locomotion
  dataset: mujoco/hopper/medium-v0

Hopper-v5@medium-replay:
  <<: *calql_locomotion
  dataset: local/hopper/medium-replay-v0

Hopper-v5@medium-expert:
  <<: *calql_locomotion
  dataset: local/hopper/medium-expert-v0

Hopper-v5@expert:
  <<: *calql_locomotion
  dataset: mujoco/hopper/expert-v0

Walker2d-v5:
  <<: *calql_locomotion
  dataset: mujoco/walker2d/medium-v0

Walker2d-v5@medium-replay:
  <<: *calql_locomotion
  dataset: local/walker2d/medium-replay-v0

Walker2d-v5@medium-expert:
  <<: *calql_locomotion
  dataset: local/walker2d/medium-expert-v0

Walker2d-v5@expert:
  <<: *calql_locomotion
  dataset: mujoco/walker2d/expert-v0

# Small tasks that run in minutes on a CPU. Build their data first:
#   python -m sb3_bcql.datasets build --env Pendulum-v1 --levels random medium --steps 10000 --sac-steps 10000
#   python -m sb3_bcql.datasets build --env InvertedPendulum-v5 --levels random medium --steps 10000 --sac-steps 10000
_small: &calql_small
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  actor_learning_rate: !!float 1e-4
  batch_size: 256
  cql_alpha: 5.0
  cql_n_actions: 10
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[64, 64])"

Pendulum-v1:
  <<: *calql_small
  dataset: local/pendulum/medium-v0

Pendulum-v1@random:
  <<: *calql_small
  dataset: local/pendulum/random-v0

InvertedPendulum-v5:
  <<: *calql_small
  n_timesteps: 3000
  dataset: local/invertedpendulum/random-v0

InvertedPendulum-v5@medium:
  <<: *calql_small
  dataset: local/invertedpendulum/medium-v0
