#!/usr/bin/env bash
# Issue 34's GPU call: every benchmark that needs the card, in one command on one warm machine.
#
#   tools/gpu_bench.sh OUT [LIMIT_S]      # LIMIT_S: the whole command's budget (default 570)
#
#   1. bench.qp at 1/1024/4096/16384 QPs, 80 iterations (the env's), with the XLA ADMM
#      (inverse), the one-robot Pallas kernel (pallas) and the several-robots kernel
#      (pallas_multi), side by side in one process (compile apart, median of repeats;
#      results/bench/qp_<card>.{md,json});
#   2. bench.env at 1024/4096/8192 envs on flat ground (task running) and on the block field
#      (task blocks), our env beside plain MJX + PD (env_<card>[_blocks].{md,json});
#   3. bench.env variants=trained,trained_warp where warp-lang is importable (env.physics=warp,
#      docs/env.md); where it is not (its wheel, 149 MB for 1.18.0, does not fit the 64 MiB a
#      GPU call carries), the log says so and the JAX rows stand alone.
# Each part gets a share of LIMIT_S (its own budget_s= and a `timeout`); what a part finished is
# kept when a later one runs out. Everything lands in OUT/bench, the logs in OUT/logs, and
# OUT/machine.txt; `tar czf` OUT for the 8-file limit. Needs PYTHONPATH holding the dependencies
# (the device README's wheel line).
set -u
out=${1:?usage: tools/gpu_bench.sh OUT [LIMIT_S]}
limit=${2:-570}
export PYTHONUNBUFFERED=1
mkdir -p "$out/bench" "$out/logs"
{ date -u; nproc; nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>&1;
  git rev-parse HEAD 2>/dev/null || echo "${RLMPC_GIT_REVISION:-unknown}"; } > "$out/machine.txt"
part() {  # part NAME SECONDS module args...
  local name=$1 seconds=$2; shift 2
  echo "== $name ($seconds s) $(date -u +%T)"
  timeout "$seconds" python3 -m "$@" out="$out/bench" budget_s=$(( seconds > 90 ? seconds - 60 : 30 )) \
      > "$out/logs/$name.log" 2>&1
  echo "$name exit $?" | tee -a "$out/logs/$name.log"
  tail -n 12 "$out/logs/$name.log"
}
if python3 -c "import warp" 2>/dev/null; then have_warp=1; else have_warp=0; fi
# Shares of LIMIT_S: bench.qp's twelve rows (three solvers, four batches, each batch's inputs
# sampled and compiled apart) need about a third; without warp its share goes to the others.
if [ $have_warp = 1 ]; then
  qp_s=$(( limit * 30 / 100 )); flat_s=$(( limit * 25 / 100 )); field_s=$(( limit * 30 / 100 ))
else
  qp_s=$(( limit * 36 / 100 )); flat_s=$(( limit * 30 / 100 )); field_s=$(( limit * 34 / 100 ))
fi
part qp "$qp_s" rlmpc_jax.bench.qp batches=1,1024,4096,16384 solvers=inverse,pallas,pallas_multi \
    iters=80
part env_flat "$flat_s" rlmpc_jax.bench.env task=running envs=1024,4096,8192
part env_field "$field_s" rlmpc_jax.bench.env task=blocks envs=1024,4096,8192
if [ $have_warp = 1 ]; then
  part env_warp $(( limit * 15 / 100 )) rlmpc_jax.bench.env task=running envs=1024 \
      variants=trained,trained_warp steps=5 repeats=3
else
  echo "env.physics=warp not timed: warp-lang is not importable here" | tee "$out/logs/env_warp.log"
fi
ls "$out/bench"
