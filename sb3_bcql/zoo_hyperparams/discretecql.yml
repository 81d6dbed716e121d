# DiscreteCQL in rl-zoo format: python -m sb3_bcql.train --algo discretecql --env CartPole-v1 [--dataset random]
#
# The keys and --dataset work as in cql.yml (its header says how). The datasets are built locally on the
# Discrete-action envs, their behaviour learner SB3's DQN with rl-zoo's settings:
# python -m sb3_bcql.datasets build --env CartPole-v1 --levels random medium noisy-expert --sac-steps 50000
# Classic-control settings (those of benchmarks/bench_discrete.py): double DQN with CQL's penalty (alpha 1,
# d3rlpy's default), lr 1e-3, batch 64, the target copied every 100 steps, 2x256 nets, observations standardised.
# d3rlpy's Atari settings (lr 6.25e-5, batch 32, a copy every 8000 steps) are the class's defaults.
# `policy: QRMlpPolicy` trains the QR-DQN variant (policy_kwargs n_quantiles).
# One timestep is one gradient step.

# Shared settings (keys starting with "_" are templates, never selected).
_classic: &discretecql_classic
  n_timesteps: !!float 2e4
  policy: MlpPolicy
  learning_rate: !!float 1e-3
  batch_size: 64
  gamma: 0.99
  tau: 1.0
  target_update_interval: 100
  alpha: 1.0
  double_q: true
  normalize_observations: true
  policy_kwargs: "dict(net_arch=[256, 256])"

CartPole-v1:
  <<: *discretecql_classic
  dataset: local/cartpole/medium-v0

CartPole-v1@random:
  <<: *discretecql_classic
  dataset: local/cartpole/random-v0

CartPole-v1@medium:
  <<: *discretecql_classic
  dataset: local/cartpole/medium-v0

CartPole-v1@medium-replay:
  <<: *discretecql_classic
  dataset: local/cartpole/medium-replay-v0

CartPole-v1@expert:
  <<: *discretecql_classic
  dataset: local/cartpole/expert-v0

CartPole-v1@noisy-expert:
  <<: *discretecql_classic
  dataset: local/cartpole/noisy-expert-v0

Acrobot-v1:
  <<: *discretecql_classic
  dataset: local/acrobot/medium-v0

Acrobot-v1@random:
  <<: *discretecql_classic
  dataset: local/acrobot/random-v0

Acrobot-v1@medium:
  <<: *discretecql_classic
  dataset: local/acrobot/medium-v0

Acrobot-v1@medium-replay:
  <<: *discretecql_classic
  dataset: local/acrobot/medium-replay-v0

Acrobot-v1@expert:
  <<: *discretecql_classic
  dataset: local/acrobot/expert-v0

Acrobot-v1@noisy-expert:
  <<: *discretecql_classic
  dataset: local/acrobot/noisy-expert-v0

LunarLander-v3:
  <<: *discretecql_classic
  dataset: local/lunarlander/medium-v0

LunarLander-v3@random:
  <<: *discretecql_classic
  dataset: local/lunarlander/random-v0

LunarLander-v3@medium:
  <<: *discretecql_classic
  dataset: local/lunarlander/medium-v0

LunarLander-v3@medium-replay:
  <<: *discretecql_classic
  dataset: local/lunarlander/medium-replay-v0

LunarLander-v3@expert:
  <<: *discretecql_classic
  dataset: local/lunarlander/expert-v0

LunarLander-v3@noisy-expert:
  <<: *discretecql_classic
  dataset: local/lunarlander/noisy-expert-v0
