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
#     preset's twin=realistic with randomisation; from the committed blocks policy when there is
#     one, INIT=none: from scratch) for TRAIN_S seconds, then stopped (SIGTERM); its latest export
#     (written at every epoch, renamed into place) becomes <work>/policies/a1_blocks_kalman_uneven.npz;
#   GPU: the policy's MJX evaluation on its task (EVAL_ENVS envs, 1024; cut off after
#     EVAL_TIMEOUT_S s, 400: alone on the card it takes about 220 s), beside
#   CPU: the table's RL half (`controllers=rl add_to=<baseline half>`, 15 jobs) once the baseline
#     half is done, riser by riser (13 cm first, `riser=`), each merged onto the one before:
#     <work>/heldout_0.15/curve_heldout.json is the whole table.
# CPU_JOB="<command line>": run on the CPU cores from the start, beside everything else, in the
# work folder, its outputs under cpu_out/ (copied by every call).
# GPU_JOB="<command line>": run on the GPU once the TRAIN list and its evaluations are done (at
# once with TRAIN empty), in the work folder, its outputs under gpu_out/ (copied by every call),
# e.g. the paper table's MJX column at 1024 envs (docs/training.md).
# POLICY_IN=<blocks policy> (copied at start) skips the blocks training: the RL half runs that
# policy, and the GPU trains TRAIN instead (default: nothing), the GPU queue's step 2 in the same
# hold: TRAIN="running:400 turning:700" trains each name for its seconds (SIGTERM at the end of
# its share; `follow ... TRAIN_LEFT_S` moves the current one's), one after the other, from its
# committed file (`init_policy=policies/a1_<name>.npz`; INIT=none: from scratch), then evaluates
# it in MJX at EVAL_ENVS envs beside the next training. Names: running, turning, uncertainty, stairs,
# turning_kalman (task turning on env.estimator=kalman), blocks (the blocks recipe above). Each
# name's run is <work>/runs/<name>, its policy <work>/trained/a1_<name>.npz, its evaluation
# <work>/eval/a1_<name>.json (docs/training.md).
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
  for d in bench heldout_baseline heldout_0.13 heldout_0.10 heldout_0.15 eval cpu_out gpu_out; do
    [ -d "$W/$d" ] && cp -a "$W/$d" "$out/"
  done
  for run in "$W"/runs/*/; do
    [ -d "$run" ] || continue
    mkdir -p "$out/runs/$(basename "$run")"
    for f in progress.csv config.yaml state.json policy.npz exports; do
      [ -e "$run/$f" ] && cp -a "$run/$f" "$out/runs/$(basename "$run")/"
    done
  done
  [ -d "$W/trained" ] && cp -a "$W/trained" "$out/"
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
  # CPU_JOB: one more command line for the CPU cores from the start (run in the work folder,
  # JAX on the CPU; its outputs under cpu_out/, which every call copies), e.g. the CPU loop's
  # experiments of a table the policies do not change.
  ( if [ -n "${CPU_JOB:-}" ]; then
      mkdir -p "$W/cpu_out"
      JAX_PLATFORMS=cpu OPENBLAS_NUM_THREADS=1 bash -c "$CPU_JOB" > logs/cpu_job.log 2>&1
      echo "cpu job exit $?" >> logs/cpu_job.log
    fi
    touch "$W/cpu_done" ) &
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
  mkdir -p policies eval trained runs
  # train_one NAME SECONDS TASK ARGS...: one training stopped at its share, its latest export
  # (written at every epoch, renamed into place) kept, then its MJX evaluation in the background.
  train_one() {
    local name=$1 secs=$2 task=$3; shift 3
    local init=(); [ "${INIT:-policies}" != none ] && [ -f "policies_init/a1_$name.npz" ] &&
      init=(init_policy="policies_init/a1_$name.npz")
    echo "driver: train $name ${secs} s ${init[*]} $(date -u +%T)"
    echo $(( $(date +%s) + secs )) > train_deadline
    python3 -m rlmpc_jax.train task=$task preset="${PRESET:-gpu}" "$@" "${init[@]}" \
        total_steps="${TOTAL_STEPS:-40000000}" compilation_cache=/tmp/jaxcache \
        out="$W/runs/$name" > logs/train_$name.log 2>&1 &
    local trainer=$!
    while kill -0 "$trainer" 2>/dev/null; do  # `follow ... TRAIN_LEFT_S` moves the deadline
      [ "$(date +%s)" -ge "$(cat train_deadline)" ] && kill -TERM "$trainer"
      sleep 5
    done
    wait "$trainer"
    echo "driver: train $name exit $? $(date -u +%T)"
    cp "runs/$name/policy.npz" "trained/a1_$name.npz" || return 1
    local est=(); for a in "$@"; do case $a in env.estimator=*) est=("$a");; esac; done
    ( timeout "${EVAL_TIMEOUT_S:-400}" python3 -m rlmpc_jax.evaluate policy="trained/a1_$name.npz" \
          envs="${EVAL_ENVS:-1024}" "${est[@]}" env.twin=realistic \
          out="eval/a1_$name.json" > "logs/eval_$name.log" 2>&1
      echo "driver: eval $name exit $? $(date -u +%T)" ) &
  }
  spec() {  # NAME -> its task and arguments
    case $1 in
      running|turning|uncertainty|stairs) echo "$1";;
      turning_kalman) echo "turning env.estimator=kalman";;
      blocks|blocks_kalman_uneven) echo "blocks env.estimator=kalman_uneven";;
      *) echo "driver: unknown TRAIN name $1" >&2; return 1;;
    esac
  }
  if [ -f "$W/policy_in.npz" ]; then  # POLICY_IN: a blocks policy made before
    echo "driver: the RL half runs the policy of POLICY_IN $(date -u +%T)"
    cp "$W/policy_in.npz" policies/a1_blocks_kalman_uneven.npz
    train=${TRAIN:-}
  else
    train=${TRAIN:-blocks_kalman_uneven:$train_s}
  fi
  ( for item in $train; do  # the GPU's list, beside the table on the CPU cores
      name=${item%%:*}; secs=${item#*:}
      args=$(spec "$name") || continue
      train_one "$name" "$secs" $args
    done
    wait
    [ -f trained/a1_blocks_kalman_uneven.npz ] && [ ! -f "$W/policy_in.npz" ] &&
      cp trained/a1_blocks_kalman_uneven.npz policies/
    if [ -n "${GPU_JOB:-}" ]; then
      mkdir -p "$W/gpu_out"
      echo "driver: gpu job $(date -u +%T)"
      bash -c "$GPU_JOB" > logs/gpu_job.log 2>&1
      echo "driver: gpu job exit $? $(date -u +%T)"
    fi
    touch "$W/gpu_done" ) &
  gpu=$!
  # Without POLICY_IN the RL half needs the blocks policy trained above.
  [ -f "$W/policy_in.npz" ] || wait "$gpu"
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
  while [ ! -f "$W/gpu_done" ] || [ ! -f "$W/cpu_done" ]; do sleep 5; done
  touch "$W/done"
  echo "driver: done $(date -u +%T)"
  exit 0
fi

if [ "$mode" = start ]; then
  rm -rf "$W"; mkdir -p "$W/logs" "$W/none"
  cp -a src assets experiments "$W/"
  cp -a policies "$W/policies_init"  # TRAIN's starting points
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
for f in "$W"/logs/train_*.log; do
  [ -f "$f" ] && { echo "== $(basename "$f" .log)"; grep -E '^\[train\]' "$f" | tail -3; }
done
for f in heldout_baseline heldout_rl cpu_job gpu_job; do
  echo "== $f"
  [ -f "$W/logs/$f.log" ] && tr '\r' '\n' < "$W/logs/$f.log" | grep -v '^ *$' | tail -2
done
echo "== bench"; grep -h -E 'envs|device' "$W"/logs/bench_*.log 2>/dev/null | tail -8
ls "$out"
