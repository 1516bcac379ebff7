#!/usr/bin/env bash
# The evidence table's two GPU-machine parts in one go (docs/evidence.md):
#   1. the CPU-loop table at 20 seeds with jobs=CPU_JOBS processes, timed (wall_s in each JSON);
#   2. beside it, the MJX column at MJX_ENVS envs a case on the GPU, MJX_JOBS cases at a time.
# Usage: tools/gpu_evidence.sh OUT_DIR [CPU_JOBS] [MJX_ENVS] [MJX_JOBS] [LIMIT_S]
# Writes OUT_DIR/cpu/*.json, OUT_DIR/mjx/*_mjx.json, cpu.log, mjx.log and machine.txt; copy the
# JSONs into results/twin/ (TWIN=ideal: results/paper, the ideal plant) and regenerate the
# tables from them (tests/test_experiments.py checks the headline copy):
#   python -c "from rlmpc_jax.experiments import table; print(table.paper_table('results/twin'), end='')" | tee results/twin/paper_table.md > results/paper_table.md
set -u
out=${1:?usage: tools/gpu_evidence.sh OUT_DIR [CPU_JOBS] [MJX_ENVS] [MJX_JOBS] [LIMIT_S]}
cpu_jobs=${2:-12}
mjx_envs=${3:-1024}
mjx_jobs=${4:-3}
limit=${5:-570}
export PYTHONUNBUFFERED=1
mkdir -p "$out/cpu" "$out/mjx"
{ date -u; nproc; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>&1; } > "$out/machine.txt"
scen="turning running run_steer offset_load payload stairs transfer"
twin=${TWIN:-realistic}  # the plant: the twin (results/twin), or TWIN=ideal (results/paper)
rows=results/twin; [ "$twin" = ideal ] && rows=results/paper
# The MJX part reads the CPU rows it sits beside from the committed results.
cp "$rows"/*.json "$out/mjx/" && rm -f "$out/mjx/"*_mjx.json
(JAX_PLATFORMS=cpu timeout "$limit" python -m rlmpc_jax.experiments $scen seeds=20 \
    jobs="$cpu_jobs" twin="$twin" out="$out/cpu" > "$out/cpu.log" 2>&1; echo "cpu rc $?" >> "$out/cpu.log") &
timeout "$limit" python -m rlmpc_jax.experiments $scen mjx="$mjx_envs" mjx_jobs="$mjx_jobs" \
    cpu=false twin="$twin" out="$out/mjx" > "$out/mjx.log" 2>&1; echo "mjx rc $?" >> "$out/mjx.log"
wait
