# Turning in place (paper Fig. 3): yaw-rate commands ramped up to ±7 rad/s.
task: turning
num_envs: 2048
total_steps: 20000000
ppo:
  learning_rate: 3.0e-4
  num_evals: 20
