#!/usr/bin/env bash
# Train (or resume) several task policies side by side on one GPU inside a time budget, for
# machines that allow commands of limited length. Used to train the committed policies/.
#
#   experiments/train/gpu_job.sh fresh|resume BUDGET_S OUT_DIR TASK... [-- key=value ...]
#
# fresh: start runs under /tmp/runs/<task>; resume: unpack .runs/runs.tgz there first and continue.
# Each run is stopped after BUDGET_S seconds (checkpoints are written at every evaluation, so at
# most one evaluation interval is lost). Afterwards only the latest checkpoint of each run is kept
# and everything is packed into OUT_DIR/runs.tgz (resume input for the next command).
set -u
mode=$1; budget=$2; out=$3; shift 3
tasks=(); extra=()
while [ $# -gt 0 ]; do
  if [ "$1" = "--" ]; then shift; extra=("$@"); break; fi
  tasks+=("$1"); shift
done
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_PREALLOCATE=false
mkdir -p /tmp/runs/logs
if [ "$mode" = resume ]; then tar xzf .runs/runs.tgz -C /tmp; fi
for t in "${tasks[@]}"; do
  if [ "$mode" = resume ] && [ -f /tmp/runs/$t/config.yaml ]; then
    args=(resume=/tmp/runs/$t)
  else
    args=(task=$t out=/tmp/runs/$t)
  fi
  timeout "$budget" python3 -m rlmpc_jax.train "${args[@]}" compilation_cache=/tmp/jaxcache \
      "${extra[@]}" >> /tmp/runs/logs/$t.log 2>&1 &
done
wait
for t in "${tasks[@]}"; do
  ck=/tmp/runs/$t/checkpoints
  [ -d "$ck" ] || continue
  latest=$(ls "$ck" | grep -E '^[0-9]+$' | sort -n | tail -1)
  for d in "$ck"/*; do [ "$(basename "$d")" = "$latest" ] || rm -rf "$d"; done
done
tar czf "$out/runs.tgz" -C /tmp runs
for t in "${tasks[@]}"; do echo "== $t"; grep -E '^\[train\]|Error|error' /tmp/runs/logs/$t.log | tail -8; done
ls -la "$out"
