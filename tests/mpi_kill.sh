#!/usr/bin/env bash
# Data parallel on 2 ranks: kill -9 one rank (not rank 0) in the middle of the second epoch. The
# whole job must end soon with an error, not hang; `--resume` on 2 ranks must then end with the
# same weights, Adam state and logs, byte for byte, as a 2-rank run that was never interrupted.
# Usage: mpi_kill.sh "MPIRUN -np 2 ..." TSFM_TRAIN DATA WORK
set -euo pipefail
read -r -a mpirun <<< "$1"
train=$2 data=$3 work=$4
rm -rf "$work"
mkdir -p "$work"
common=("$data" --save-dir "$work" --height 64 --width 96 -b 2 --epochs 3 --epoch-size 2
        --val-batches 2 --threads 1 --quiet)
"${mpirun[@]}" "$train" "${common[@]}" --name whole > "$work/whole.log" 2>&1 \
  || { echo "the uninterrupted run failed:"; cat "$work/whole.log"; exit 1; }

"${mpirun[@]}" "$train" "${common[@]}" --name cut > "$work/cut.log" 2>&1 &
job=$!
# Wait for the first epoch's checkpoint and the first step of the second epoch (step 3).
for _ in $(seq 1 1200); do
  if [ -f "$work/cut/checkpoint.safetensors" ] && grep -q '^3,' "$work/cut/progress_log_full.csv" 2>/dev/null; then
    break
  fi
  kill -0 "$job" 2>/dev/null || { echo "the run ended before it could be killed"; cat "$work/cut.log"; exit 1; }
  sleep 0.1
done
# Rank 1: the tsfm-train whose environment says so.
victim=""
for p in $(pgrep -f -- "--name cut"); do
  if tr '\0' '\n' < "/proc/$p/environ" 2>/dev/null | grep -qx 'OMPI_COMM_WORLD_RANK=1'; then victim=$p; fi
done
[ -n "$victim" ] || { echo "no rank 1 found"; exit 1; }
kill -9 "$victim"
start=$(date +%s)
status=0
wait "$job" || status=$?
took=$(( $(date +%s) - start ))
[ "$status" -ne 0 ] || { echo "the job ended with status 0 after a rank was killed"; exit 1; }
[ "$took" -le 60 ] || { echo "the job took ${took} s to end after a rank was killed"; exit 1; }
echo "rank 1 killed: the job ended in ${took} s with status $status"
grep -q '^3,' "$work/cut/progress_log_full.csv" || { echo "not killed mid-epoch"; exit 1; }
if grep -q '^5,' "$work/cut/progress_log_full.csv"; then echo "killed too late (epoch 3)"; exit 1; fi

"${mpirun[@]}" "$train" "${common[@]}" --name cut --resume > "$work/resume.log" 2>&1 \
  || { echo "the resumed run failed:"; cat "$work/resume.log"; exit 1; }
grep -q "resumed from" "$work/resume.log" || { echo "no resume message:"; cat "$work/resume.log"; exit 1; }
status=0
for f in dispnet_checkpoint.safetensors exp_pose_checkpoint.safetensors checkpoint.safetensors \
         progress_log_full.csv progress_log_summary.csv validation.json; do
  if cmp -s "$work/whole/$f" "$work/cut/$f"; then echo "same: $f"; else echo "DIFFERENT: $f"; status=1; fi
done
rm -rf "$work"
exit $status
