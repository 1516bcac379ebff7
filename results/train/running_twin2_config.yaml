task: running
robot: a1
num_envs: 8192
total_steps: 40000000
seed: 0
out: /tmp/terrain/runs/running
preset: gpu
resume: ''
overwrite: false
compilation_cache: /tmp/jaxcache
export_every: 4
init_policy: policies_init/a1_running.npz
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
  batch_size: 256
  num_minibatches: 32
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
  num_evals: 40
  num_eval_envs: 128
  run_evals: false
  deterministic_eval: false
  log_training_metrics: true
  normalize_observations: true
env:
  twin: realistic
  randomize:
    enabled: true
