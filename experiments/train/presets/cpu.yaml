# A real (if short) training on a CPU, for a laptop or a machine without a GPU: 128 envs (the
# 2-core development machine runs the uncertainty env at about 470 policy steps/s with 32 or
# 128 envs, `python -m rlmpc_jax.bench.env envs=32,128`, so more envs buy no speed there),
# 256 trajectories of 20 steps per PPO update (5120 env steps), no evaluation rollouts during
# training (one episode of sequential steps costs as much as ~25 updates there); a checkpoint
# and policy.npz every 215 k steps. An uncertainty policy of 2.37 M steps took 99 minutes on
# 2 cores (350-480 steps/s, first epoch after about 10 minutes;
# results/eval/a1_uncertainty_cpu_2.37M.json).
num_envs: 128
total_steps: 3000000
ppo:
  learning_rate: 3.0e-4
  batch_size: 64
  num_minibatches: 4
  num_updates_per_batch: 4
  num_evals: 15
  run_evals: false
# The robot twin (rlmpc_jax/twin.py: motor envelopes, latency, the MPC's nominal model, sensor
# model) with its domain randomisation (twin.RandomizeConfig) is the presets' training plant;
# env.twin=ideal env.randomize.enabled=false trains on the plant of the committed policies.
env:
  twin: realistic
  randomize:
    enabled: true
