#!/usr/bin/env bash
# Faults of a training run that need real processes or real file systems (the in-process ones are
# tests/test_faults.cpp): two trainers on one run folder, the lock of a killed one; and, where this
# user may mount a tmpfs (root), a disk that fills up at a checkpoint and a read-only run folder
# (elsewhere it exits 77 after the first part, which ctest reports as skipped).
# Usage: faults.sh TSFM_TRAIN DATA WORK
set -euo pipefail
train=$1 data=$2 work=$3
rm -rf "$work"
mkdir -p "$work"
common=("$data" --height 96 --width 128 -b 1 --epoch-size 2 --val-batches 1 --threads 1 --quiet)
fail() { echo "FAIL: $*"; exit 1; }

# Two trainers: the second refuses, naming the first's pid; once the first is killed (-9), its
# lock is gone with it.
"$train" "${common[@]}" --save-dir "$work" --name two --epochs 50 > /dev/null 2>&1 &
first=$!
trap 'kill -9 $first 2> /dev/null || true' EXIT
for _ in $(seq 1 600); do [ -s "$work/two/run.lock" ] && break; sleep 0.05; done
[ "$(cat "$work/two/run.lock")" = "$first" ] || fail "run.lock does not hold the first's pid"
if "$train" "${common[@]}" --save-dir "$work" --name two --epochs 1 2> "$work/second.txt"; then
  fail "a second trainer ran on the same run folder"
fi
grep -q "another trainer (pid $first) is running in this run folder" "$work/second.txt" ||
  { cat "$work/second.txt"; fail "the refusal does not name the first trainer"; }
grep -q -- "--name" "$work/second.txt" || fail "the refusal does not name the flag to change"
kill -9 $first; wait $first 2>/dev/null || true
"$train" "${common[@]}" --save-dir "$work" --name two --epochs 1 ||
  fail "a killed trainer's lock blocked the next"
echo "ok: a second trainer is refused with the first's pid; a killed one's lock is released"

mnt="$work/mnt"
mkdir -p "$mnt"
if ! mount -t tmpfs -o size=1m tmpfs "$mnt" 2> /dev/null; then
  echo "skipped: this user cannot mount a tmpfs (the full disk and the read-only folder)"
  exit 77
fi
umount "$mnt"
trap 'umount "$mnt" 2> /dev/null || true' EXIT

# A read-only run folder: refused before the first step, naming the flag and the folder.
mount -t tmpfs -o ro,size=1m tmpfs "$mnt"
if "$train" "${common[@]}" --save-dir "$mnt" --name ro --epochs 1 2> "$work/ro.txt"; then
  fail "training ran in a read-only folder"
fi
grep -q -- "--save-dir: cannot create the run folder $mnt/ro (Read-only file system)" "$work/ro.txt" ||
  { cat "$work/ro.txt"; fail "the refusal does not name the folder and the reason"; }
umount "$mnt"
echo "ok: a read-only run folder is refused before the first step"

# A disk that fills up: room for the first epoch's files and half a checkpoint more. The second
# epoch's checkpoint fails with the system's reason; the first's stays, byte for byte, and loads.
"$train" "${common[@]}" --save-dir "$work" --name ref --epochs 1 > /dev/null
used=$(du -sb "$work/ref" | cut -f1)
ck=$(stat -c %s "$work/ref/checkpoint.safetensors")
disp=$(stat -c %s "$work/ref/dispnet_checkpoint.safetensors")
size_kb=$(( (used + ck / 2 + disp) / 1024 + 256 ))
mount -t tmpfs -o size=${size_kb}k tmpfs "$mnt"
if "$train" "${common[@]}" --save-dir "$mnt" --name full --epochs 2 2> "$work/full.txt"; then
  fail "the run did not notice the full disk"
fi
grep -q "/full/checkpoint.safetensors: write failed (No space left on device); the file is unchanged" \
  "$work/full.txt" || { cat "$work/full.txt"; fail "the error does not name the file and the reason"; }
cmp "$mnt/full/checkpoint.safetensors" "$work/ref/checkpoint.safetensors" ||
  fail "the previous checkpoint changed"
[ -z "$(find "$mnt/full" -name '*.tmp.*')" ] || fail "a temporary file was left on the full disk"
cp -r "$mnt/full" "$work/full"
umount "$mnt"
"$train" "${common[@]}" --save-dir "$work" --name full --epochs 2 --resume > "$work/resumed.txt" ||
  fail "the run does not resume from the checkpoint the full disk left"
echo "ok: a full disk stops the run naming the file; the previous checkpoint is intact and resumes"
rm -rf "$work"
