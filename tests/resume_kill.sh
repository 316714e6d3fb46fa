#!/usr/bin/env bash
# kill -9 in the middle of an epoch, then --resume: the run must end with the same weights, Adam
# state and logs, byte for byte, as a run that was never interrupted; a resume with other
# settings is refused, naming the flags.
# Usage: resume_kill.sh TSFM_TRAIN DATA WORK
set -euo pipefail
train=$1 data=$2 work=$3
rm -rf "$work"
common=("$data" --save-dir "$work" --height 96 --width 128 -b 1 --epochs 3 --epoch-size 2
        --val-batches 1 --threads 1 --quiet)
# The uninterrupted run goes on beside the one that is killed (one thread each).
"$train" "${common[@]}" --name whole &
whole=$!

"$train" "${common[@]}" --name cut &
pid=$!
# Wait for the first epoch's checkpoint and the first step of the second epoch (step 3).
for _ in $(seq 1 1200); do
  if [ -f "$work/cut/checkpoint.safetensors" ] && grep -q '^3,' "$work/cut/progress_log_full.csv" 2>/dev/null; then
    break
  fi
  kill -0 "$pid" 2>/dev/null || { echo "the run ended before it could be killed"; exit 1; }
  sleep 0.1
done
kill -9 "$pid"
wait "$pid" 2>/dev/null || true
grep -q '^3,' "$work/cut/progress_log_full.csv" || { echo "not killed mid-epoch"; exit 1; }
if grep -q '^5,' "$work/cut/progress_log_full.csv"; then echo "killed too late (epoch 3)"; exit 1; fi
echo "killed mid-epoch 2; resuming"
"$train" "${common[@]}" --name cut --resume
wait "$whole" || { echo "the uninterrupted run failed"; exit 1; }
status=0
for f in dispnet_checkpoint.safetensors exp_pose_checkpoint.safetensors checkpoint.safetensors \
         dispnet_model_best.safetensors progress_log_full.csv progress_log_summary.csv validation.json; do
  if cmp -s "$work/whole/$f" "$work/cut/$f"; then echo "same: $f"; else echo "DIFFERENT: $f"; status=1; fi
done
# Other settings are refused, each named by its flag with both values as the flag gives them.
if "$train" "${common[@]}" --name cut --resume --seed 7 --no-augment 2> "$work/refused.txt"; then
  echo "a resume with other settings ran"; status=1
elif grep -q -- "--seed 0 (now 7), --no-augment false (now true)" "$work/refused.txt"; then
  echo "refused: other settings"
else
  echo "the refusal does not name the flags:"; cat "$work/refused.txt"; status=1
fi
rm -rf "$work"
exit $status
