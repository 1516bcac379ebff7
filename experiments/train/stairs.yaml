# Blind stairs (paper Fig. 7): trot at 0.3 m/s up a flight, risers 2-13 cm across the envs, swing height fixed at 8 cm.
task: stairs
num_envs: 2048
total_steps: 20000000
ppo:
  learning_rate: 3.0e-4
  num_evals: 20
