# High-speed running (paper Fig. 4): flying trot, forward-speed curriculum up to 3.5 m/s.
task: running
num_envs: 2048
total_steps: 20000000
ppo:
  learning_rate: 3.0e-4
  num_evals: 20
