#!/usr/bin/env bash
# The terrain work's GPU machine job (blind terrain, paper Sec. III: foot reaction), as one driver
# that outlives a command, so that consecutive commands on the same warm machine follow it:
#
#   tools/gpu_terrain.sh start OUT WAIT_S TRAIN_S   # launch the driver, then follow it WAIT_S s
#   tools/gpu_terrain.sh follow OUT WAIT_S [TRAIN_LEFT_S]
#       # follow it WAIT_S s more (or until it is done); TRAIN_LEFT_S: stop the training that
#       # many seconds from now instead of at TRAIN_S (the policy is the last epoch's export)
#
# Every call copies what is ready into OUT (logs, benchmark files, the training's progress and
# policy exports, the curve files) and prints where each part stands. The driver, in order:
#   CPU, from the start, beside the GPU work: the held-out stairs table's baseline half
#     (`experiments.curves heldout controllers=baseline`, 20 seeds, estimator=kalman_uneven,
#     twin=realistic, 12 jobs): the baseline does not depend on the policy;
#   GPU: `bench.env` at 4096 envs on flat ground (task running) and on the block field (task
#     blocks), one after the other on this machine (BENCH_TASKS); then, with BENCH_VARIANTS set,
#     `bench.env task=blocks variants=$BENCH_VARIANTS` (the block field's env with one change
#     undone at a time, cut off after BENCH_BUDGET_S s);
#   GPU: training on the blocks (`train task=blocks preset=gpu env.estimator=kalman_uneven`, the
#     preset's twin=realistic with randomisation) for TRAIN_S seconds, then stopped (SIGTERM); its
#     latest export (written at every epoch, renamed into place) becomes <work>/policies/a1_blocks_kalman_uneven.npz;
#   GPU: the policy's MJX evaluation on its task (256 envs), beside
#   CPU: the table's RL half (`controllers=rl add_to=<baseline half>`, 15 jobs) once the baseline
#     half is done, riser by riser (13 cm first, `riser=`), each merged onto the one before:
#     <work>/heldout_0.15/curve_heldout.json is the whole table.
# POLICY_IN=<blocks policy> (copied at start) skips the training and its evaluation: the RL half
# runs that policy, so the GPU is free for another job in the same hold (docs/training.md).
# The package (src, assets, experiments) is copied to the work folder at the start, so a later
# command's working tree does not change the code the driver runs. Needs PYTHONPATH holding the dependencies (the device
# README's wheel line).
set -u
mode=$1; out=$2; wait_s=$3
W=/tmp/terrain
export PYTHONUNBUFFERED=1

collect() {
  mkdir -p "$out"
  cp -a "$W/logs" "$out/" 2>/dev/null
  for d in bench heldout_baseline heldout_0.13 heldout_0.10 heldout_0.15 eval; do
    [ -d "$W/$d" ] && cp -a "$W/$d" "$out/"
  done
  if [ -d "$W/run" ]; then
    mkdir -p "$out/run"
    for f in progress.csv config.yaml state.json policy.npz exports; do
      [ -e "$W/run/$f" ] && cp -a "$W/run/$f" "$out/run/"
    done
  fi
  [ -d "$W/policies" ] && cp -a "$W/policies" "$out/"
}

if [ "$mode" = _drive ]; then
  train_s=$4
  cd "$W" || exit 1
  export PYTHONPATH="$W/src:$PYTHONPATH"
  cpu() { JAX_PLATFORMS=cpu OPENBLAS_NUM_THREADS=1 python3 "$@"; }
  # Sizes, all overridable (a dry run on a CPU: SEEDS=1 QUICK=true ...). A short GPU lease:
  # RISERS_BASE="0.13 0.10 0.15" runs the baseline half riser by riser (a cut-off keeps the
  # risers done), RISERS_RL="" leaves the RL half to another machine (`experiments.curves
  # heldout controllers=rl add_to=<work>/heldout_baseline/curve_heldout.json`).
  common=(heldout seeds="${SEEDS:-20}" quick="${QUICK:-false}" estimator=kalman_uneven
          twin=realistic)
  echo "driver: start $(date -u +%T)"
  # BASE_ADD_TO (copied at start): a baseline half already made, the risers added to it.
  ( onto=""; [ -f "$W/base_add_to.json" ] && onto="$W/base_add_to.json"
    for riser in ${RISERS_BASE-all}; do  # each part merged onto the one before
      cpu -m rlmpc_jax.experiments.curves "${common[@]}" controllers=baseline riser=$riser \
          jobs="${JOBS_BASE:-12}" policies="$W/none" ${onto:+add_to=$onto} \
          out="$W/heldout_baseline_$riser" >> logs/heldout_baseline.log 2>&1
      echo "riser $riser exit $?" >> logs/heldout_baseline.log
      onto="$W/heldout_baseline_$riser/curve_heldout.json"
      rm -rf "$W/heldout_baseline"; cp -a "$W/heldout_baseline_$riser" "$W/heldout_baseline"
    done
    touch "$W/baseline_done" ) &
  for task in ${BENCH_TASKS-running blocks}; do  # BENCH_TASKS="": the whole hold trains
    echo "driver: bench.env $task $(date -u +%T)"
    python3 -m rlmpc_jax.bench.env task=$task envs="${BENCH_ENVS:-4096}" out="$W/bench" > logs/bench_$task.log 2>&1
  done
  if [ -n "${BENCH_VARIANTS:-}" ]; then  # the block field's env, one change undone at a time
    echo "driver: bench.env variants $BENCH_VARIANTS $(date -u +%T)"
    python3 -m rlmpc_jax.bench.env task=blocks envs="${BENCH_ENVS:-4096}" steps=5 repeats=3 \
        variants="$BENCH_VARIANTS" budget_s="${BENCH_BUDGET_S:-400}" out="$W/bench" \
        > logs/bench_variants.log 2>&1
  fi
  mkdir -p policies eval
  if [ -f "$W/policy_in.npz" ]; then  # POLICY_IN: a blocks policy made before, no training
    echo "driver: no training, the policy of POLICY_IN $(date -u +%T)"
    cp "$W/policy_in.npz" policies/a1_blocks_kalman_uneven.npz
  else
    echo "driver: train ${train_s} s $(date -u +%T)"
    echo $(( $(date +%s) + train_s )) > train_deadline
    python3 -m rlmpc_jax.train task=blocks preset="${PRESET:-gpu}" env.estimator=kalman_uneven \
        total_steps="${TOTAL_STEPS:-40000000}" out="$W/run" > logs/train.log 2>&1 &
    trainer=$!
    while kill -0 "$trainer" 2>/dev/null; do  # `follow ... TRAIN_LEFT_S` moves the deadline
      [ "$(date +%s)" -ge "$(cat train_deadline)" ] && kill -TERM "$trainer"
      sleep 5
    done
    wait "$trainer"
    echo "driver: train exit $? $(date -u +%T)"
    cp run/policy.npz policies/a1_blocks_kalman_uneven.npz || { touch "$W/done"; exit 1; }
    ( timeout 400 python3 -m rlmpc_jax.evaluate policy=policies/a1_blocks_kalman_uneven.npz \
          envs="${EVAL_ENVS:-256}" env.estimator=kalman_uneven env.twin=realistic \
          out=eval/a1_blocks_kalman_uneven.json > logs/eval.log 2>&1 ) &
  fi
  while [ ! -f "$W/baseline_done" ]; do sleep 5; done
  # The RL half riser by riser, 13 cm first, each part merged onto the last: a command cut off
  # keeps the risers done. With RISERS_BASE="" the baseline half is BASE_ADD_TO's.
  onto="$W/heldout_baseline/curve_heldout.json"
  [ -f "$onto" ] || onto="$W/base_add_to.json"
  for riser in ${RISERS_RL-0.13 0.10 0.15}; do
    echo "driver: RL half, riser $riser $(date -u +%T)"
    cpu -m rlmpc_jax.experiments.curves "${common[@]}" controllers=rl riser=$riser \
        jobs="${JOBS_RL:-15}" policies="$W/policies" add_to="$onto" out="$W/heldout_$riser" \
        >> logs/heldout_rl.log 2>&1
    echo "driver: riser $riser exit $? $(date -u +%T)"
    onto="$W/heldout_$riser/curve_heldout.json"
  done
  wait
  touch "$W/done"
  echo "driver: done $(date -u +%T)"
  exit 0
fi

if [ "$mode" = start ]; then
  rm -rf "$W"; mkdir -p "$W/logs" "$W/none"
  cp -a src assets experiments "$W/"
  [ -n "${BASE_ADD_TO:-}" ] && cp "$BASE_ADD_TO" "$W/base_add_to.json"
  [ -n "${POLICY_IN:-}" ] && cp "$POLICY_IN" "$W/policy_in.npz"
  cp "$0" "$W/driver.sh"  # bash reads a script as it runs: the driver runs a copy
  setsid nohup bash "$W/driver.sh" _drive "$out" 0 "$4" > "$W/logs/driver.log" 2>&1 < /dev/null &
elif [ "$mode" = follow ]; then
  if [ $# -ge 4 ]; then
    echo $(( $(date +%s) + $4 )) > "$W/train_deadline"; echo "training stops in $4 s"
  fi
else
  echo "usage: tools/gpu_terrain.sh start OUT WAIT_S TRAIN_S | follow OUT WAIT_S [TRAIN_LEFT_S]" >&2
  exit 2
fi
end=$(( $(date +%s) + wait_s ))
while [ "$(date +%s)" -lt "$end" ] && [ ! -f "$W/done" ]; do sleep 5; done
collect
echo "== driver"; cat "$W/logs/driver.log"
echo "== train"; grep -E '^\[train\]' "$W/logs/train.log" 2>/dev/null | tail -4
for f in heldout_baseline heldout_rl; do
  echo "== $f"
  [ -f "$W/logs/$f.log" ] && tr '\r' '\n' < "$W/logs/$f.log" | grep -v '^ *$' | tail -2
done
echo "== bench"; grep -h -E 'envs|device' "$W"/logs/bench_*.log 2>/dev/null | tail -8
ls "$out"
