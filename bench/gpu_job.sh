#!/usr/bin/env bash
# Everything the GPU part of the project should yield, written under one folder
# as it goes, so a job cut short keeps what was finished:
#
#   bench/gpu_job.sh train OUT   the recipe sized for one GPU (straight, 8 kg,
#                                train/configs/gpu.toml) with its schedule
#                                shortened to TRAIN_ITERS iterations (default
#                                200, about 300 s on one H200) to fit one job,
#                                at most TRAIN_S seconds of training (default
#                                400; counted from the end of the first
#                                iteration, in which Warp builds its kernels:
#                                about a minute more on a fresh machine),
#                                checkpointed at the end,
#                                then its end-of-run evaluation on MuJoCo C
#                                over FINAL_EVAL starts (default 64; 0 to
#                                evaluate the returned policy elsewhere);
#                                OUT gets config.json, policy.npz,
#                                metrics.jsonl.gz, eval.tar and train.log
#                                CONFIG=gpu-joystick trains that recipe instead,
#                                at its own length unless TRAIN_ITERS is set
#                                (into runs/gpu-joystick; RUN=DIR names another;
#                                train deletes only a folder it made itself)
#   bench/gpu_job.sh resume OUT  the same run continued from its last checkpoint
#                                for at most TRAIN_S more seconds of training:
#                                a second job on the same machine
#                                (runs/ stays there between jobs), since the
#                                recipe's 850 iterations do not fit one job;
#                                OUT gets the same files; with no CONFIG or RUN
#                                it continues the run 'train' last started here.
#                                The first job sets
#                                the whole run's length (TRAIN_ITERS=850, say,
#                                with TRAIN_S stopping it): the noise schedule
#                                is a share of it, so resume keeps it
#   bench/gpu_job.sh bench OUT   the benchmark rows at batch 4096 (env,
#                                physics limit, the three training layouts,
#                                brax's PPO, MuJoCo C on the host's cores),
#                                written to OUT/gpu.json after every row; then
#                                MJX's JAX and Warp implementations at 4096
#                                and 8192 (OUT/gpu-impl.json) where warp-lang
#                                is installed
#   bench/gpu_job.sh all OUT     both, in that order
#
# Each part runs under its own time limit; a failure of one part does not
# stop the other.  The deterministic evaluation of the returned policy runs
# anywhere afterwards (python -m train.evaluate OUT_RUN --episodes 16).
set -u
part=${1:-all}
out=${2:-${OUT:-gpu-out}}
mkdir -p "$out"
export PYTHONUNBUFFERED=1
py=${PYTHON:-python3}
train_s=${TRAIN_S:-400}
final_eval=${FINAL_EVAL:-64}
# More flags for train.train's first call (a smoke test on a CPU, say:
# TRAIN_ARGS="--num-envs 8 --unroll-length 5 --backend mujoco").
read -r -a train_args <<<"${TRAIN_ARGS:-}"
for a in ${train_args[@]+"${train_args[@]}"}; do
  case "$a" in --run-dir|--run-dir=*|--run_dir|--run_dir=*)
    echo "bench/gpu_job.sh: name the run directory with RUN=DIR, not in TRAIN_ARGS (resume and the files it returns read RUN)" >&2
    exit 2 ;;
  esac
done
# Which recipe 'train' runs (a file of train/configs/), and its run directory.
# The straight recipe is cut to 200 iterations unless TRAIN_ITERS says
# otherwise (the schedule then finishes in one job); any other recipe keeps
# its own length unless TRAIN_ITERS is set.
config=${CONFIG:-gpu}
if [ "$config" = gpu ]; then
  run=${RUN:-runs/gpu-straight}; train_iters=${TRAIN_ITERS:-200}
else
  run=${RUN:-runs/$config}; train_iters=${TRAIN_ITERS:-}
fi
# 'train' records the run it started here, and 'resume' without CONFIG or RUN
# continues that one, not the straight recipe's folder.
last=runs/.gpu_job_last
if [ "$part" = resume ] && [ -z "${CONFIG:-}" ] && [ -z "${RUN:-}" ] && [ -f "$last" ]; then
  run=$(cat "$last")
fi
# What 'train' may delete: only a folder it made itself (this marker in it).
marker=.gpu_job_run
status=0

log() { echo "[gpu_job $(date +%H:%M:%S)] $*" | tee -a "$out/job.log"; }

# What a job returns of the run: a few files are easier to copy back, so the
# evaluation summaries travel as one tar.
collect_run() {
  for f in config.json policy.npz; do
    [ -f "$run/$f" ] && cp "$run/$f" "$out/$f"
  done
  [ -f "$run/metrics.jsonl" ] && gzip -c "$run/metrics.jsonl" >"$out/metrics.jsonl.gz"
  [ -d "$run/eval" ] && tar -cf "$out/eval.tar" -C "$run" eval
  return 0
}

run_train() {
  if [ -e "$run" ] && [ ! -f "$run/$marker" ]; then
    log "train: $run exists and was not made by this script; not deleting it (RUN=another folder, or remove it yourself)"
    return 1
  fi
  rm -rf "$run"
  mkdir -p "$run" "$(dirname "$last")" && touch "$run/$marker" && echo "$run" >"$last"
  local iters=(); [ -n "$train_iters" ] && iters=(--num-iterations "$train_iters")
  log "train: $config, ${train_iters:-its own number of} iterations, at most ${train_s} s of training, into $run"
  local t0=$SECONDS
  # Compilation is excluded from the time limit; allow it and the end-of-run
  # evaluation 240 s on top.
  timeout $((train_s + 240)) "$py" -m train.train --config "$config" --run-dir "$run" \
    ${iters[@]+"${iters[@]}"} --time-limit "$train_s" --final-eval "$final_eval" \
    --no-progress ${train_args[@]+"${train_args[@]}"} >"$out/train.log" 2>&1
  local rc=$?
  log "train: exit $rc after $((SECONDS - t0)) s"
  collect_run
  return $rc
}

run_resume() {
  if [ ! -d "$run/checkpoints" ]; then
    log "resume: no $run/checkpoints on this machine (a fresh machine: the run it would continue is not here); run 'train' instead"
    return 1
  fi
  log "resume: $run for at most ${train_s} s more of training"
  local t0=$SECONDS
  # Appended: the train job's log stays when the same OUT is used again.
  timeout $((train_s + 240)) "$py" -m train.train --resume "$run" --time-limit "$train_s" \
    --final-eval "$final_eval" --no-progress >>"$out/train.log" 2>&1
  local rc=$?
  log "resume: exit $rc after $((SECONDS - t0)) s"
  collect_run
  return $rc
}

run_bench() {
  log "bench: batch 4096 rows into $out/gpu.json"
  local t0=$SECONDS
  timeout 560 "$py" -m quadteam.benchmark --batch 4096 --steps 50 --training 4096 \
    --unroll 25 --minibatches 8 --mujoco-c 1024 --out "$out/gpu.json" >"$out/bench.log" 2>&1
  local rc=$?
  log "bench: exit $rc after $((SECONDS - t0)) s"
  # MJX's two implementations side by side at 4096 and 8192 environments
  # (env steps and the decentralized training iteration): the figures that
  # decide auto's choice on a GPU (mjx-warp where warp-lang is installed,
  # 4.1x mjx's training iteration on one H100: PERF.md).  Warp needs
  # warp-lang, an optional extra; without it the rows above ran on mjx.
  if "$py" -c "import warp" 2>/dev/null; then
    log "bench: mjx and mjx-warp at 4096 and 8192 into $out/gpu-impl.json"
    t0=$SECONDS
    timeout 420 "$py" -m quadteam.benchmark --backend mjx mjx-warp --batch 4096 8192 \
      --steps 50 --training 4096 --layouts decentralized --unroll 25 --minibatches 8 \
      --out "$out/gpu-impl.json" >"$out/bench-impl.log" 2>&1 || rc=1
    log "bench: implementations done after $((SECONDS - t0)) s"
  else
    log "bench: warp-lang is not installed here, so no mjx-warp rows (pip install warp-lang)"
  fi
  return $rc
}

nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv >>"$out/job.log" 2>&1 || true
case "$part" in
  train) run_train || status=1 ;;
  resume) run_resume || status=1 ;;
  bench) run_bench || status=1 ;;
  all) run_train || status=1; run_bench || status=1 ;;
  *) echo "usage: bench/gpu_job.sh train|resume|bench|all [OUT]" >&2; exit 2 ;;
esac
exit $status
