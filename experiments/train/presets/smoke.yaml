# A few PPO iterations on the CPU in minutes (CI and the README's main-job command).
num_envs: 4
total_steps: 400
out: runs/smoke
ppo:
  unroll_length: 5
  batch_size: 4
  num_minibatches: 2
  num_updates_per_batch: 1
  num_evals: 2
  num_eval_envs: 4
  value_hidden: [64, 64]
env:
  episode_s: 0.6
