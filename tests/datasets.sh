#!/usr/bin/env bash
# The real datasets' layouts end to end: the synthetic world written as ViViD and as MS2 are
# distributed (tsfm-synth --layout), converted by tsfm-prepare, trained on for two steps and
# evaluated, MS2 on its test_day and test_night splits; the results must be finite numbers.
# Usage: datasets.sh BIN_DIR WORK
set -euo pipefail
bin=$1 work=$2
rm -rf "$work"
mkdir -p "$work"
synth=("$bin/tsfm-synth" --width 64 --height 64 --frames 12 --threads 1 --quiet)
train=("$bin/tsfm-train" --height 64 --width 64 -b 1 --epochs 1 --epoch-size 2 --val-batches 1
       --threads 1 --quiet --save-dir "$work/runs")
evaluate=("$bin/tsfm-eval" --height 64 --width 64 --threads 1 --json)
# The first number after "key": in a JSON file.
value() { grep -o "\"$1\": [-0-9.e+]*" "$2" | head -1 | sed 's/.*: //'; }
finite() {
  local v
  v=$(value "$1" "$2")
  case "$v" in
    ''|*nan*|*inf*) echo "$2: $1 is '$v', expected a finite number"; exit 1 ;;
  esac
  echo "$2: $1 = $v"
}

# ViViD: rendered at 128 x 128, prepared to 64 x 64 (depth stays at 128 x 128, as published).
"${synth[@]}" --layout vivid --out "$work/vivid_raw" --indoor-train 1 --indoor-test 1 \
  --outdoor-train 0 --outdoor-test 0
"$bin/tsfm-prepare" --threads 1 --quiet vivid "$work/vivid_raw" "$work/vivid" --width 64 --height 64
"${train[@]}" "$work/vivid" --name vivid
"${evaluate[@]}" "$work/vivid" --pretrained-disp "$work/runs/vivid/dispnet_model_best.safetensors" \
  --pretrained-pose "$work/runs/vivid/exp_pose_model_best.safetensors" > "$work/vivid_eval.json"
finite abs_rel "$work/vivid_eval.json"
finite ate "$work/vivid_eval.json"

# MS2: outdoor, one training sequence, one night and one day test sequence.
"${synth[@]}" --layout ms2 --out "$work/ms2_raw" --indoor-train 0 --indoor-test 0 \
  --outdoor-train 1 --outdoor-test 2
"$bin/tsfm-prepare" --threads 1 --quiet ms2 "$work/ms2_raw" "$work/ms2"
"${train[@]}" "$work/ms2" --name ms2 --scene-type outdoor
"${evaluate[@]}" "$work/ms2" --split test_day_outdoor.txt --split test_night_outdoor.txt \
  --pretrained-disp "$work/runs/ms2/dispnet_model_best.safetensors" > "$work/ms2_eval.json"
# One result a split, each with its name and a finite AbsRel.
for split in test_day_outdoor.txt test_night_outdoor.txt; do
  grep -q "\"split\": \"$split\"" "$work/ms2_eval.json" || { echo "no result for $split"; exit 1; }
done
n=0
for v in $(grep -o '"abs_rel": [^,}]*' "$work/ms2_eval.json" | sed 's/.*: //'); do
  case "$v" in ''|*nan*|*inf*|null) echo "ms2: abs_rel '$v'"; exit 1 ;; esac
  n=$((n + 1))
done
[ "$n" -ge 2 ] || { echo "ms2: $n abs_rel values, expected one a split"; exit 1; }
echo "ms2: abs_rel on test_day and test_night: $(grep -o '"abs_rel": [^,}]*' "$work/ms2_eval.json" | sed 's/.*: //' | tr '\n' ' ')"
echo "datasets: ViViD and MS2 layouts prepared, trained on and evaluated"
