#!/bin/sh
# Trains the planner meant to ship as weights/planner-small.safetensors, from nothing: expert
# data (TIGRIS capped at 850 px, 1600 blob and 1600 Gaussian maps, seeded), then training of
# the small network in two stages (below), then the manifest entry. About 20 min of data and
# 70 min of training on a 2-core VM without a GPU (validation plans run on lavapipe). Every stage resumes: rerun the script after a kill and it continues
# (maps already made are kept, training resumes from its checkpoint).
#
#   sh scripts/train.sh            # writes out/train/..., then weights/ and the manifest
#   SCALE=paper sh scripts/train.sh  # the paper's 22,000 + 20,000 maps (about 5 h of data)
set -eu
cd "$(dirname "$0")/.."
OUT=${OUT:-out/train}
if [ "${SCALE:-small}" = paper ]; then BLOBS=22000; GAUSS=20000; else BLOBS=1600; GAUSS=1600; fi
cargo build --release
B=target/release/diffippo-gpu
$B dataset --kind blobs --count "$BLOBS" --seed 2401 --out "$OUT/train-blobs" --expert tigris --total-budget 850
$B dataset --kind gaussians --count "$GAUSS" --seed 2402 --out "$OUT/train-gaussians" --expert tigris --total-budget 850
$B dataset --kind mixed --count 32 --seed 2403 --out "$OUT/val-mixed"
# Stage 1: the plain noise loss from a seeded random network (the shipped run stopped here at
# step 1168). Stage 2: from stage 1's weights, the v-prediction loss (--v-loss), which weights
# errors of the predicted x0 alike at every noise level.
S1="$OUT/stage1.safetensors"
W="$OUT/planner-small.safetensors"
if [ ! -f "$S1" ]; then
  RESUME=""
  if [ -f "$OUT/stage1.ckpt" ]; then RESUME="--resume $OUT/stage1.ckpt"; fi
  # shellcheck disable=SC2086
  $B train --dataset "$OUT/train-blobs" "$OUT/train-gaussians" --out "$S1" --config small \
    --steps 1168 --batch 16 --lr 5e-4 --warmup 100 --seed 1 \
    --val "$OUT/val-mixed" --val-every 500 --val-maps 8 --checkpoint-every 120 --json $RESUME > "$OUT/stage1-report.json"
fi
if [ -f "$OUT/planner-small.ckpt" ]; then START="--resume $OUT/planner-small.ckpt"; else START="--init $S1"; fi
# shellcheck disable=SC2086
$B train --dataset "$OUT/train-blobs" "$OUT/train-gaussians" --out "$W" --config small \
  --steps 1513 --batch 16 --lr 5e-4 --warmup 100 --seed 1 --v-loss \
  --val "$OUT/val-mixed" --val-every 500 --val-maps 8 --checkpoint-every 120 --json $START > "$OUT/train-report.json"
cp "$W" weights/planner-small.safetensors
cp "$OUT/planner-small.png" weights/planner-small-training.png
python3 - "$OUT/train-report.json" <<'PY'
import hashlib, json, sys
report = json.load(open(sys.argv[1]))
data = open("weights/planner-small.safetensors", "rb").read()
entry = {
    "file": "planner-small.safetensors",
    "sha256": hashlib.sha256(data).hexdigest(),
    "bytes": len(data),
    "parameters": report["n_params"],
    "dtype": "f16",
    "config": "small",
    "made_by": "scripts/train.sh",
    "card": "MODEL_CARD.md",
    "steps": {"stage1_plain_loss": 1168, "stage2_v_loss": report["steps"]},
    "final_losses": report["final_losses"],
    "validation": report["validation"],
}
manifest = json.load(open("weights/manifest.json"))
manifest["files"] = [f for f in manifest["files"] if f["file"] != entry["file"]] + [entry]
json.dump(manifest, open("weights/manifest.json", "w"), indent=2)
print(json.dumps(entry, indent=2))
PY
echo "check the validation and benchmark numbers before shipping; then update weights/MODEL_CARD.md"
