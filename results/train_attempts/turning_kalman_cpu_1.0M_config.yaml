task: turning
robot: a1
num_envs: 128
total_steps: 1500000
seed: 0
out: runs/cpu_turn_kalman
preset: cpu
resume: ''
compilation_cache: ''
devices: '1'
coordinator: ''
num_processes: 1
process_id: 0
ppo:
  learning_rate: 0.0003
  entropy_cost: 0.001
  discounting: 0.99
  gae_lambda: 0.95
  clipping_epsilon: 0.2
  unroll_length: 20
  batch_size: 64
  num_minibatches: 4
  num_updates_per_batch: 4
  reward_scaling: 1.0
  max_grad_norm: 1.0
  distribution: normal
  init_noise_std: 0.3
  policy_init_scale: 0.01
  policy_hidden:
  - 256
  - 32
  - 256
  value_hidden:
  - 256
  - 256
  - 256
  num_evals: 10
  num_eval_envs: 128
  run_evals: false
  log_training_metrics: true
  normalize_observations: true
env:
  estimator: kalman
