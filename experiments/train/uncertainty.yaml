# Walking under disturbances (paper §V-B): trot, random commands, the authors' random external forces
# and moments (their vertical force is the load model; payloads are tested, not trained).
task: uncertainty
num_envs: 2048
total_steps: 20000000
ppo:
  learning_rate: 3.0e-4
  num_evals: 20
