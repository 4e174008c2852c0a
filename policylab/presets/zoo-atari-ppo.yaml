# PPO on Atari as rl-baselines3-zoo trains it (hyperparams/ppo.yml, the `atari` entry) on
# Stable-Baselines3's PPO; keys the yml leaves out are SB3 2.x defaults (ppo/ppo.py), and the env
# is SB3's AtariWrapper with its defaults (*NoFrameskip-v4 ids: no sticky actions). The network
# is the Nature CNN trunk shared by actor and critic (SB3 CnnPolicy), orthogonal init.
description: >-
  RL-Zoo's Atari PPO: 8 envs x 128 steps, 4 epochs of 4 minibatches of 256, Adam 2.5e-4 and
  clip range 0.1 both annealed linearly to 0, gamma 0.99, lambda 0.95, entropy 0.01, value
  0.5, gradient norm 0.5, normalized advantages, 10M steps, clipped rewards, life loss as
  terminal.
applies_to: [ppo]
settings:
  total_timesteps: 10000000
  num_envs: 8
  num_steps: 128
  num_minibatches: 4
  update_epochs: 4
  learning_rate: 2.5e-4
  anneal_lr: true
  clip_eps: 0.1
  anneal_clip: true
  clip_vloss: false
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5
  norm_adv: true
  clip_reward: true
  terminal_on_life_loss: true
optional: []
sources:
  total_timesteps: "zoo hyperparams/ppo.yml atari: n_timesteps 1e7"
  num_envs: "zoo hyperparams/ppo.yml atari: n_envs 8"
  num_steps: "zoo hyperparams/ppo.yml atari: n_steps 128"
  num_minibatches: "zoo hyperparams/ppo.yml atari: batch_size 256 of 8 x 128 = 1024"
  update_epochs: "zoo hyperparams/ppo.yml atari: n_epochs 4"
  learning_rate: "zoo hyperparams/ppo.yml atari: learning_rate lin_2.5e-4"
  anneal_lr: "zoo hyperparams/ppo.yml atari: lin_ (linear schedule to 0)"
  clip_eps: "zoo hyperparams/ppo.yml atari: clip_range lin_0.1"
  anneal_clip: "zoo hyperparams/ppo.yml atari: lin_ (linear schedule to 0)"
  clip_vloss: "SB3 PPO default clip_range_vf=None"
  gamma: "SB3 PPO default gamma=0.99"
  gae_lambda: "SB3 PPO default gae_lambda=0.95"
  ent_coef: "zoo hyperparams/ppo.yml atari: ent_coef 0.01"
  vf_coef: "zoo hyperparams/ppo.yml atari: vf_coef 0.5"
  max_grad_norm: "SB3 PPO default max_grad_norm=0.5"
  norm_adv: "SB3 PPO default normalize_advantage=True (per minibatch)"
  clip_reward: "SB3 AtariWrapper default clip_reward=True (sign)"
  terminal_on_life_loss: "SB3 AtariWrapper default terminal_on_life_loss=True (EpisodicLifeEnv)"
