#!/bin/sh
# Trains the CLIP meant to ship as weights/clip-aerial, from nothing: 1200 procedural towns
# (seed 25, 1000 m at 1 m/px, the styles in turn, 1-3 fires each) cut into 64 windows of
# 224 px at stride 112 resampled to 64 px with 4 captions each (about 10 min on 2 cores), 30
# held-out towns (seed 26), the caption tokenizer, then 1000 SigLIP steps of 256 pairs
# (about 100 min on a 2-core VM without a GPU) and the belief maps of 5 held-out towns on
# lavapipe. Every stage resumes: rerun after a kill and it continues (towns already made are
# kept, training resumes from its checkpoint).
#
#   sh scripts/train-clip.sh      # writes out/train-clip/..., then weights/clip-aerial and the manifest
set -eu
cd "$(dirname "$0")/.."
OUT=${OUT:-out/train-clip}
cargo build --release
B=target/release/diffippo-gpu
mkdir -p "$OUT"
$B clip-dataset --towns 1200 --seed 25 --out "$OUT/train" --shard 0/2 > "$OUT/shard0.log" 2>&1 &
PID=$!
$B clip-dataset --towns 1200 --seed 25 --out "$OUT/train" --shard 1/2 > "$OUT/shard1.log"
wait $PID
# both shards done: one more call learns the tokenizer if neither saw the other's towns
$B clip-dataset --towns 1200 --seed 25 --out "$OUT/train" > /dev/null
$B clip-dataset --towns 30 --seed 26 --out "$OUT/val" > /dev/null
RESUME=""
if [ -f "$OUT/model.ckpt" ]; then RESUME="--resume $OUT/model.ckpt"; fi
# shellcheck disable=SC2086
$B train-clip --data "$OUT/train" --val "$OUT/val" --out "$OUT/model" --steps 1000 --batch 256 \
  --context 20 --seed 25 --json $RESUME > "$OUT/report.json"
rm -rf weights/clip-aerial.new && mkdir -p weights/clip-aerial.new
cp "$OUT/model/config.json" "$OUT/model/model.safetensors" "$OUT/model/tokenizer.json" weights/clip-aerial.new/
cp "$OUT/model/training.png" weights/clip-aerial.new/training.png
if [ -f weights/clip-aerial/MODEL_CARD.md ]; then cp weights/clip-aerial/MODEL_CARD.md weights/clip-aerial.new/; fi
rm -rf weights/clip-aerial && mv weights/clip-aerial.new weights/clip-aerial
python3 scripts/manifest-clip.py "$OUT/report.json"
echo "check the evaluation (report.json: validation, belief) before shipping; then update weights/clip-aerial/MODEL_CARD.md"
