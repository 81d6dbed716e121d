# BCQL (Boundary-CQL) in rl-zoo format: python -m sb3_bcql.train --algo bcql --env Hopper-v5 [--dataset medium-replay]
#
# An entry key is an env id (its default task, medium for the locomotion envs) or `<env id>@<task>`;
# `--dataset <task>` picks `<env id>@<task>`, `--dataset <dataset id>` the entry using that id (else the
# env's default entry with the id replaced). `dataset` is the Minari id: the public `mujoco/<env>/{medium,expert}-v0`
# where they exist (download=True fetches them), locally built `local/<env>/<level>-v0` otherwise
# (python -m sb3_bcql.datasets build --env Hopper-v5 --levels medium-replay medium-expert).
# `local/<env>/medium-expert-v0` can also be made from the public medium and expert data, with no local training:
# python -m sb3_bcql.datasets combine mujoco/hopper/medium-v0 mujoco/hopper/expert-v0 --id local/hopper/medium-expert-v0
# (medium-replay is the behaviour learner's replay buffer, which only the local builder has). The public datasets
# carry no reference returns: their normalised scores use D4RL's for the same robot.
# Locomotion settings: CORL's CQL (alpha 10, actor lr 3e-5, critic lr 3e-4, 3x256 nets, N=10, state
# normalisation, 1M gradient steps). One timestep is one gradient step.
# BCQL adds the paper's settings: lambda = 1, K = 5000 generator steps, beta_G = 1, and a CQL reference
# policy trained first for 100k steps (reference_policy: path/to/cql.zip reuses a trained one).

# Shared settings (keys starting with "_" are templates, never selected).
_locomotion: &bcql_locomotion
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
  reference_policy: cql           # pi_pre: a CQL trained first (the paper's choice), or a saved model's path
  reference_steps: 100000
  boundary_weight: 1.0            # lambda of Eq. 6, the paper's default (Table 3)
  generator_steps: 5000           # K of Algorithm 1, the paper's value
  generator_kwargs: {entropy_weight: 1.0}   # beta_G of Eq. 4 (paper Table 2 sweeps 0.2-2.0)

HalfCheetah-v5:
  <<: *bcql_locomotion
  dataset: mujoco/halfcheetah/medium-v0

HalfCheetah-v5@medium-replay:
  <<: *bcql_locomotion
  dataset: local/halfcheetah/medium-replay-v0

HalfCheetah-v5@medium-expert:
  <<: *bcql_locomotion
  dataset: local/halfcheetah/medium-expert-v0

HalfCheetah-v5@expert:
  <<: *bcql_locomotion
  dataset: mujoco/halfcheetah/expert-v0

Hopper-v5:
  <<: *bcql_locomotion
  dataset: mujoco/hopper/medium-v0

Hopper-v5@medium-replay:
  <<: *bcql_locomotion
  dataset: local/hopper/medium-replay-v0

Hopper-v5@medium-expert:
  <<: *bcql_locomotion
  dataset: local/hopper/medium-expert-v0

Hopper-v5@expert:
  <<: *bcql_locomotion
  dataset: mujoco/hopper/expert-v0

Walker2d-v5:
  <<: *bcql_locomotion
  dataset: mujoco/walker2d/medium-v0

Walker2d-v5@medium-replay:
  <<: *bcql_locomotion
  dataset: local/walker2d/medium-replay-v0

Walker2d-v5@medium-expert:
  <<: *bcql_locomotion
  dataset: local/walker2d/medium-expert-v0

Walker2d-v5@expert:
  <<: *bcql_locomotion
  dataset: mujoco/walker2d/expert-v0

# Small tasks that run in minutes on a CPU. Build their data first:
#   python -m sb3_bcql.datasets build --env Pendulum-v1 --levels random medium --steps 10000 --sac-steps 10000
#   python -m sb3_bcql.datasets build --env InvertedPendulum-v5 --levels random medium --steps 10000 --sac-steps 10000
_small: &bcql_small
  n_timesteps: 10000
  policy: MlpPolicy
  learning_rate: !!float 3e-4
  actor_learning_rate: !!float 1e-4
  batch_size: 256
  cql_alpha: 5.0
  cql_n_actions: 10
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[64, 64])"
  reference_policy: cql
  reference_steps: 2000
  boundary_weight: 1.0
  generator_steps: 500
  generator_kwargs: {entropy_weight: 1.0}

Pendulum-v1:
  <<: *bcql_small
  dataset: local/pendulum/medium-v0

Pendulum-v1@random:
  <<: *bcql_small
  dataset: local/pendulum/random-v0

InvertedPendulum-v5:
  <<: *bcql_small
  n_timesteps: 3000
  dataset: local/invertedpendulum/random-v0

InvertedPendulum-v5@medium:
  <<: *bcql_small
  dataset: local/invertedpendulum/medium-v0
