# Walking under load and disturbances (paper §V-B): trot, random commands, external forces, payloads.
task: uncertainty
num_envs: 2048
total_steps: 20000000
ppo:
  learning_rate: 3.0e-4
  num_evals: 20
