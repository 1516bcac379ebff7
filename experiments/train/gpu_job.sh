#!/usr/bin/env bash
# Train (or resume) task policies one after another on one GPU inside a time budget, for machines
# that allow commands of limited length. Used to train the committed policies/.
#
#   experiments/train/gpu_job.sh fresh|resume BUDGET_S OUT_DIR TASK... [-- key=value ...]
#
# fresh: start runs under /tmp/runs/<task>; resume: unpack .runs/runs.tgz there first and continue
# (a task without a run there starts fresh). The tasks run in turn, each given an equal share of
# what is left of BUDGET_S, and are stopped at the end of their share (checkpoints are written at
# every epoch, so at most one epoch is lost). The runs, with the latest checkpoint of each, are packed
# into OUT_DIR/runs.tgz (resume input for the next command) every minute and at the end, with the
# compilation cache in OUT_DIR/jaxcache.tgz when it is small enough to carry back.
#
# Why in turn and not side by side: four trainings sharing one H100 (time-sliced between
# processes) each made less than one 1.06 M-step epoch plus its evaluation in 380 s, far below what
# the env benchmark gives one process; one process with many envs keeps the GPU for itself.
set -u
mode=$1; budget=$2; out=$3; shift 3
tasks=(); extra=()
while [ $# -gt 0 ]; do
  if [ "$1" = "--" ]; then shift; extra=("$@"); break; fi
  tasks+=("$1"); shift
done
export PYTHONUNBUFFERED=1
mkdir -p /tmp/runs/logs
if [ "$mode" = resume ]; then tar xzf .runs/runs.tgz -C /tmp; fi
# A cold machine has an empty compilation cache: bring back the one the previous command packed.
if [ ! -d /tmp/jaxcache ] && [ -f .runs/jaxcache.tgz ]; then tar xzf .runs/jaxcache.tgz -C /tmp; fi
# pack: the runs, each with only its latest finished checkpoint (orbax renames a checkpoint to its
# step number once written), into OUT_DIR/runs.tgz, replaced atomically. Run at the end and every
# PACK_EVERY_S seconds meanwhile, so that a command stopped at its time limit still hands back
# the last checkpoint (a machine taken back mid-command hands back nothing either way).
pack() {
  local stage=/tmp/pack_stage
  rm -rf "$stage"; mkdir -p "$stage"
  cp -a /tmp/runs "$stage/runs" 2>/dev/null || return 0  # a copy: files rewritten in place too
  for ck in "$stage"/runs/*/checkpoints; do
    [ -d "$ck" ] || continue
    latest=$(ls "$ck" | grep -E '^[0-9]+$' | sort -n | tail -1)
    for d in "$ck"/*; do [ "$(basename "$d")" = "$latest" ] || rm -rf "$d"; done
  done
  tar czf "$out/runs.tgz.part" -C "$stage" runs && mv "$out/runs.tgz.part" "$out/runs.tgz"
  rm -rf "$stage"
}
rm -f /tmp/pack_stop
( waited=0
  while [ ! -f /tmp/pack_stop ]; do
    sleep 5; waited=$((waited + 5))
    if [ "$waited" -ge "${PACK_EVERY_S:-60}" ]; then pack; waited=0; fi
  done ) &
packer=$!
deadline=$(( $(date +%s) + budget ))
left=${#tasks[@]}
for t in "${tasks[@]}"; do
  share=$(( (deadline - $(date +%s)) / left )); left=$((left - 1))
  if [ "$mode" = resume ] && [ -f /tmp/runs/$t/config.yaml ]; then
    args=(resume=/tmp/runs/$t)
  else
    args=(task=$t out=/tmp/runs/$t)
  fi
  echo "== $t: ${share} s"
  timeout "$share" python3 -m rlmpc_jax.train "${args[@]}" compilation_cache=/tmp/jaxcache \
      "${extra[@]}" >> /tmp/runs/logs/$t.log 2>&1
  grep -E '^\[train\]|Error|error' /tmp/runs/logs/$t.log | tail -6
done
touch /tmp/pack_stop; wait "$packer"  # no periodic pack may land after the final one
pack
# The compiled executables too, when small enough to travel back (16 MiB a file) and on again.
if [ -d /tmp/jaxcache ] && [ "$(du -sm /tmp/jaxcache | cut -f1)" -le 15 ]; then
  tar czf "$out/jaxcache.tgz" -C /tmp jaxcache
fi
ls -la "$out"
