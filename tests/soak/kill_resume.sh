#!/usr/bin/env bash
# Kill soak: a training run is killed with SIGKILL at N random moments and resumed each time;
# then it must end with the same weights, Adam state, logs and validation files, bit for bit, as
# a run that was never interrupted. Every third kill waits for a checkpoint being written (its
# temporary file) and kills then. The moments come from SEED: a failure can be replayed.
# A part that runs to its end before its kill comes closes a chain: that chain's files are
# compared with the uninterrupted run's then, and a new chain starts from scratch; the last
# chain is compared at the end. So every kill is checked, whichever chain it fell in.
# Usage: kill_resume.sh N TSFM_TRAIN DATA WORK [SEED]
set -euo pipefail
n=$1 train=$2 data=$3 work=$4 seed=${5:-1}
RANDOM=$seed
rm -rf "$work"
mkdir -p "$work"
common=("$data" --save-dir "$work" --height 96 --width 128 -b 1 --epochs 6 --epoch-size 2
        --val-batches 1 --threads 1 --quiet)

start=$(date +%s%N)
"$train" "${common[@]}" --name whole > "$work/whole.log" 2>&1 || { cat "$work/whole.log"; exit 1; }
whole_ms=$(( ($(date +%s%N) - start) / 1000000 ))
echo "the uninterrupted run took ${whole_ms} ms; killing another $n times"

cut="$work/cut"
files=(dispnet_checkpoint.safetensors exp_pose_checkpoint.safetensors checkpoint.safetensors
       checkpoint.prev.safetensors dispnet_model_best.safetensors exp_pose_model_best.safetensors
       best.json progress_log_full.csv progress_log_summary.csv validation.json run.json curves.png)
status=0 chains=0 chain_first=1
# Compares the chain that has just ended (kills chain_first..kills) with the uninterrupted run.
compare_chain() {
  chains=$((chains + 1))
  local bad=0 f
  for f in "${files[@]}"; do
    cmp -s "$work/whole/$f" "$cut/$f" || { echo "  DIFFERENT: $f"; bad=1; }
  done
  local left
  left=$(find "$cut" -name '*.tmp.*' | wc -l)
  [ "$left" -eq 0 ] || { echo "  temporary files left: $left"; bad=1; }
  local span="no kills"
  [ "$kills" -ge "$chain_first" ] && span="kills $chain_first-$kills"
  if [ $bad -eq 0 ]; then
    echo "chain $chains ($span): all ${#files[@]} files the same as the uninterrupted run's"
  else
    echo "chain $chains ($span): differs from the uninterrupted run"
    status=1
  fi
  chain_first=$((kills + 1))
}

kills=0 in_write=0 finished=0 fallbacks=0 attempt=0
while [ $kills -lt "$n" ]; do
  attempt=$((attempt + 1))
  [ $attempt -gt $((4 * n + 10)) ] && { echo "the run keeps ending before it can be killed"; exit 1; }
  args=("${common[@]}" --name cut)
  if [ -f "$cut/checkpoint.safetensors" ] || [ -f "$cut/checkpoint.prev.safetensors" ]; then
    args+=(--resume)
  fi
  "$train" "${args[@]}" > "$work/part.log" 2>&1 &
  pid=$!
  kind=random
  if [ $(( (kills + 1) % 3 )) -eq 0 ]; then
    kind="before a checkpoint write was seen"
    # Waits as long as the part runs, however slow the build (sanitizers) or the machine: the
    # part ends by itself, so this ends too.
    while kill -0 $pid 2>/dev/null; do
      # This process's own temporary (a killed one's is removed when the next one starts).
      if compgen -G "$cut/checkpoint.safetensors.tmp.$pid.*" > /dev/null; then
        kind="during a checkpoint write"
        break
      fi
      sleep 0.005
    done
  else
    # Anywhere in the first 60 % of a whole run's time: start-up, steps, validation, writes.
    delay_ms=$(( (RANDOM * 32768 + RANDOM) % (whole_ms * 6 / 10 + 1) ))
    sleep "$(printf '%d.%03d' $((delay_ms / 1000)) $((delay_ms % 1000)))"
  fi
  if kill -9 $pid 2>/dev/null; then
    wait $pid 2>/dev/null || true
    kills=$((kills + 1))
    [ "$kind" = "during a checkpoint write" ] && in_write=$((in_write + 1))
    # The last logged step; before the first, the log holds its header only (or nothing).
    step=$( (tail -n 1 "$cut/progress_log_full.csv" 2>/dev/null || true) | cut -d, -f1)
    [[ "$step" =~ ^[0-9]+$ ]] || step=none
    echo "kill $kills ($kind): after step $step"
  else
    wait $pid || { echo "a part of the run failed:"; cat "$work/part.log"; exit 1; }
    finished=$((finished + 1))
    echo "the run ended before kill $((kills + 1)); its chain is compared, then a new one starts"
    compare_chain
    rm -rf "$cut"
  fi
  grep -q "falling back to the previous generation" "$work/part.log" && fallbacks=$((fallbacks + 1))
done
args=("${common[@]}" --name cut)
if [ -f "$cut/checkpoint.safetensors" ] || [ -f "$cut/checkpoint.prev.safetensors" ]; then
  args+=(--resume)
fi
"$train" "${args[@]}" > "$work/part.log" 2>&1 || { echo "the last part failed:"; cat "$work/part.log"; exit 1; }
grep -q "falling back to the previous generation" "$work/part.log" && fallbacks=$((fallbacks + 1))
runs=runs
[ "$finished" -eq 1 ] && runs=run
echo "$kills kills ($in_write during a checkpoint write), $fallbacks resumes from the previous" \
  "generation, $finished $runs that ended first"
if [ "$n" -ge 3 ] && [ $in_write -eq 0 ]; then
  echo "no kill landed during a checkpoint write"
  exit 1
fi

compare_chain
echo "$chains chains compared, covering all $kills kills"
[ $status -eq 0 ] && rm -rf "$work"
exit $status
