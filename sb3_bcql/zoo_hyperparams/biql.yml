# BIQL (Boundary-IQL) in rl-zoo format: python -m sb3_bcql.train --algo biql --env Hopper-v5 [--dataset medium-replay]
#
# The entries and datasets are those of cql.yml (its header says how keys, --dataset and the local datasets
# work), with IQL's settings (iql.yml: CORL's IQL) and BCQL's boundary settings (bcql.yml: the paper's lambda = 1,
# K = 5000 generator steps, beta_G = 1), the reference an IQL trained first for 100k steps. One timestep is one
# gradient step.

# Shared settings (keys starting with "_" are templates, never selected).
_locomotion: &biql_locomotion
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
  policy_kwargs: "dict(net_arch=[256, 256])"   # BIQLPolicy: a state-dependent log std
  reference_policy: iql           # pi_pre: an IQL trained first with these settings, or a saved model's path
  reference_steps: 100000
  boundary_weight: 1.0            # lambda of Eq. 6, the paper's default
  boundary_entropy_estimator: matched   # the hinge at the reference's entropy (the literal 'sampled' overshoots)
  generator_steps: 5000           # K of Algorithm 1, the paper's value
  generator_kwargs: {entropy_weight: 1.0}   # beta_G of Eq. 4

HalfCheetah-v5:
  <<: *biql_locomotion
  dataset: mujoco/halfcheetah/medium-v0

HalfCheetah-v5@medium-replay:
  <<: *biql_locomotion
  dataset: local/halfcheetah/medium-replay-v0

HalfCheetah-v5@medium-expert:
  <<: *biql_locomotion
  dataset: local/halfcheetah/medium-expert-v0

HalfCheetah-v5@expert:
  <<: *biql_locomotion
  dataset: mujoco/halfcheetah/expert-v0

Hopper-v5:
  <<: *biql_locomotion
  dataset: mujoco/hopper/medium-v0

Hopper-v5@medium-replay:
  <<: *biql_locomotion
  dataset: local/hopper/medium-replay-v0

Hopper-v5@medium-expert:
  <<: *biql_locomotion
  dataset: local/hopper/medium-expert-v0

Hopper-v5@expert:
  <<: *biql_locomotion
  dataset: mujoco/hopper/expert-v0

Walker2d-v5:
  <<: *biql_locomotion
  dataset: mujoco/walker2d/medium-v0

Walker2d-v5@medium-replay:
  <<: *biql_locomotion
  dataset: local/walker2d/medium-replay-v0

Walker2d-v5@medium-expert:
  <<: *biql_locomotion
  dataset: local/walker2d/medium-expert-v0

Walker2d-v5@expert:
  <<: *biql_locomotion
  dataset: mujoco/walker2d/expert-v0

# Small tasks that run in minutes on a CPU (build their data as cql.yml says).
_small: &biql_small
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  batch_size: 256
  expectile: 0.7
  beta: 3.0
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[64, 64])"
  reference_policy: iql
  reference_steps: 2000
  boundary_weight: 1.0
  generator_steps: 500
  generator_kwargs: {entropy_weight: 1.0}

Pendulum-v1:
  <<: *biql_small
  dataset: local/pendulum/medium-v0

Pendulum-v1@random:
  <<: *biql_small
  dataset: local/pendulum/random-v0

InvertedPendulum-v5:
  <<: *biql_small
  n_timesteps: 3000
  dataset: local/invertedpendulum/random-v0

InvertedPendulum-v5@medium:
  <<: *biql_small
  dataset: local/invertedpendulum/medium-v0
