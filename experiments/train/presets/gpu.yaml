# One H100/H200 to itself: 8192 envs (the env benchmark's best throughput, 96.5 k policy steps/s
# against 34.5 k at 1024), PPO batch as MuJoCo Playground's locomotion recipes (256 × 32 minibatches
# = 8192 per pass, 163 840 env steps per training step), and no evaluation rollouts during
# training (evaluate the exports with `python -m rlmpc_jax.evaluate` afterwards).
num_envs: 8192
ppo:
  batch_size: 256
  num_minibatches: 32
  num_evals: 40
  run_evals: false
# Keep every 4th epoch's export (exports/policy_<step>.npz, 10 of 40), to read afterwards when
# the capability was reached.
export_every: 4
# The robot twin (rlmpc_jax/twin.py: motor envelopes, latency, the MPC's nominal model, sensor
# model) with its domain randomisation (twin.RandomizeConfig) is the presets' training plant;
# env.twin=ideal env.randomize.enabled=false trains on the plant of the committed policies.
env:
  twin: realistic
  randomize:
    enabled: true
