#!/usr/bin/env bash
# The real datasets' layouts end to end: the synthetic world written as ViViD and as MS2 are
# distributed (tsfm-synth --layout), converted by tsfm-prepare, trained on for two steps and
# evaluated, MS2 on its test_day and test_night splits; the results must be finite numbers. And
# tsfm-infer --stream, frames piped through it.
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
# Two models of one kind, as several seeds give: each figure's mean ± sd over them. After one
# epoch the best weights are the last ones, so the spread is 0.
v=$work/runs/vivid
rows=$("$bin/tsfm-eval" "$work/vivid" --height 64 --width 64 --threads 1 --row --name two \
  --pretrained-disp "$v/dispnet_model_best.safetensors" --pretrained-pose "$v/exp_pose_model_best.safetensors" \
  --pretrained-disp "$v/dispnet_checkpoint.safetensors" --pretrained-pose "$v/exp_pose_checkpoint.safetensors")
echo "$rows"
case "$rows" in
  "| two (2 models) | "*" ± 0.000 | "*" ± 0.0000 |") ;;
  *) echo "expected one row of mean ± sd with a spread of 0"; exit 1 ;;
esac
if "$bin/tsfm-eval" "$work/vivid" --height 64 --width 64 --threads 1 --row \
     --pretrained-disp "$v/dispnet_model_best.safetensors" \
     --pretrained-disp "$v/dispnet_checkpoint.safetensors" \
     --pretrained-pose "$v/exp_pose_checkpoint.safetensors" 2> "$work/eval_err.log"; then
  echo "one --pretrained-pose for two models was accepted"; exit 1
fi
grep -q -- "--pretrained-pose: 1 given for 2 --pretrained-disp; give one a model, or none" \
  "$work/eval_err.log" || { cat "$work/eval_err.log"; exit 1; }
# The pictures: the runs' curves (a label twice: two seeds) and one frame with each model's depth.
# A PNG's width and height are the big-endian words at bytes 16 and 20.
png_size() { od -An -tu1 -j16 -N8 "$1" | awk '{ print $1*16777216+$2*65536+$3*256+$4 "x" $5*16777216+$6*65536+$7*256+$8 }'; }
"$bin/tsfm-plot" curves "$work/curves.png" "T=$v" "T=$v" "MS=$v"
# (trained without --with-gt: one chart, the validation loss)
[ "$(png_size "$work/curves.png")" = "560x340" ] || { echo "curves.png: $(png_size "$work/curves.png")"; exit 1; }
seq=$(head -n 1 "$work/vivid/test_indoor.txt")
"$bin/tsfm-plot" frame "$work/frame.png" "$work/vivid" --sequence "$seq" --frame 1 --height 64 \
  --width 64 --zoom 1 --threads 1 --model "T=$v/dispnet_model_best.safetensors"
# RGB, thermal, ground truth and one model: 4 panels of 64, 8 px apart and around.
[ "$(png_size "$work/frame.png")" = "296x106" ] || { echo "frame.png: $(png_size "$work/frame.png")"; exit 1; }
if "$bin/tsfm-plot" frame "$work/bad.png" "$work/vivid" --sequence "$seq" --model "nolabel" \
     --height 64 --width 64 2> "$work/plot_err.log"; then
  echo "a --model without LABEL= was accepted"; exit 1
fi
grep -q -- "--model: 'nolabel' is not LABEL=PATH" "$work/plot_err.log" || { cat "$work/plot_err.log"; exit 1; }
[ ! -e "$work/bad.png" ] || { echo "a refused plot wrote its file"; exit 1; }

# Streaming, as a robot runs it: three raw 64 x 64 16-bit frames on stdin, their depth (float32,
# 64 x 64) on stdout, the rate on stderr.
head -c $((3 * 64 * 64 * 2)) /dev/zero | "$bin/tsfm-infer" --stream 64x64 --height 64 --width 64 \
  --threads 1 --pretrained-disp "$work/runs/vivid/dispnet_model_best.safetensors" \
  > "$work/stream.f32" 2> "$work/stream.log"
size=$(stat -c %s "$work/stream.f32")
[ "$size" -eq $((3 * 64 * 64 * 4)) ] || { echo "stream: $size bytes of depth, expected 3 frames"; exit 1; }
grep -q "3 frames of 64 x 64 16-bit in" "$work/stream.log" || { cat "$work/stream.log"; exit 1; }
echo "stream: $(tail -1 "$work/stream.log")"
# 8-bit AGC frames (--camera agc8), which the tool warns about.
head -c $((2 * 64 * 64)) /dev/zero | "$bin/tsfm-infer" --stream 64x64 --camera agc8 --height 64 \
  --width 64 --threads 1 --pretrained-disp "$work/runs/vivid/dispnet_model_best.safetensors" \
  > "$work/stream8.f32" 2> "$work/stream8.log"
[ "$(stat -c %s "$work/stream8.f32")" -eq $((2 * 64 * 64 * 4)) ] || { echo "agc8 stream"; exit 1; }
grep -q "warning: --camera agc8" "$work/stream8.log" || { cat "$work/stream8.log"; exit 1; }
grep -q "2 frames of 64 x 64 8-bit in" "$work/stream8.log" || { cat "$work/stream8.log"; exit 1; }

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
