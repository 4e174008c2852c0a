# A2C on Atari as rl-baselines3-zoo trains it (hyperparams/a2c.yml, the `atari` entry); keys the
# yml leaves out are SB3 2.x A2C defaults (a2c/a2c.py). Difference that remains: the zoo's
# RMSpropTFLike adds eps inside the square root and starts the square average at 1, PyTorch's
# RMSprop (used here) outside and at 0.
description: >-
  RL-Zoo's Atari A2C: 16 envs x 5 steps, RMSprop 7e-4 (alpha 0.99, eps 1e-5), entropy 0.01,
  value 0.25, gradient norm 0.5, n-step advantages (lambda 1), 10M steps, clipped rewards,
  life loss as terminal.
applies_to: [a2c]
settings:
  total_timesteps: 10000000
  num_envs: 16
  num_steps: 5
  optimizer: rmsprop
  learning_rate: 7.0e-4
  rms_alpha: 0.99
  eps: 1.0e-5
  gamma: 0.99
  gae_lambda: 1.0
  ent_coef: 0.01
  vf_coef: 0.25
  max_grad_norm: 0.5
  norm_adv: false
  clip_reward: true
  terminal_on_life_loss: true
optional: []
sources:
  total_timesteps: "zoo hyperparams/a2c.yml atari: n_timesteps 1e7"
  num_envs: "zoo hyperparams/a2c.yml atari: n_envs 16"
  num_steps: "SB3 A2C default n_steps=5"
  optimizer: "zoo hyperparams/a2c.yml atari: RMSpropTFLike"
  learning_rate: "SB3 A2C default learning_rate=7e-4"
  rms_alpha: "SB3 A2C: RMSprop(alpha=0.99, eps=rms_prop_eps)"
  eps: "zoo hyperparams/a2c.yml atari: optimizer eps 1e-5"
  gamma: "SB3 A2C default gamma=0.99"
  gae_lambda: "SB3 A2C default gae_lambda=1.0"
  ent_coef: "zoo hyperparams/a2c.yml atari: ent_coef 0.01"
  vf_coef: "zoo hyperparams/a2c.yml atari: vf_coef 0.25"
  max_grad_norm: "SB3 A2C default max_grad_norm=0.5"
  norm_adv: "SB3 A2C default normalize_advantage=False"
  clip_reward: "SB3 AtariWrapper default clip_reward=True (sign)"
  terminal_on_life_loss: "SB3 AtariWrapper default terminal_on_life_loss=True (EpisodicLifeEnv)"
