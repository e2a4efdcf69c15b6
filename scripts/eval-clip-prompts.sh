#!/bin/sh
# Measures prompt templates and negative queries with a CLIP (default: the shipped one) on
# held-out towns: one `eval-clip --json` per variant into $OUT, then a Markdown table of the
# mean AUC per query and variant. About 1 min a variant on lavapipe (2 cores).
#
#   sh scripts/eval-clip-prompts.sh [CLIP_DIR]
set -eu
cd "$(dirname "$0")/.."
OUT=${OUT:-out/eval-clip-prompts}
TOWNS=${TOWNS:-5}
mkdir -p "$OUT"
B=target/release/diffippo-gpu
CLIP=""
if [ $# -gt 0 ]; then CLIP="--clip $1"; fi
# shellcheck disable=SC2086
{
  $B eval-clip $CLIP --towns "$TOWNS" --json > "$OUT/satellite-photo.json"
  $B eval-clip $CLIP --towns "$TOWNS" --template "{}" --json > "$OUT/bare.json"
  $B eval-clip $CLIP --towns "$TOWNS" --template "an aerial photo of {}" --json > "$OUT/aerial-photo.json"
  $B eval-clip $CLIP --towns "$TOWNS" --template "{}" --template "an aerial photo of {}" \
    --template "a satellite image of {}" --template "{} seen from above" --json > "$OUT/four-templates.json"
  $B eval-clip $CLIP --towns "$TOWNS" --template "an aerial photo of {}" \
    --negative buildings --negative trees --negative "a road" --negative grass --negative "a field" \
    --json > "$OUT/aerial-photo-negatives.json"
}
python3 - "$OUT" <<'PY'
import json, os, sys
out = sys.argv[1]
rows = []
for f in sorted(os.listdir(out)):
    if not f.endswith(".json"):
        continue
    r = json.load(open(os.path.join(out, f)))
    rows.append((f[:-5], r))
qs = [q["query"] for q in rows[0][1]["queries"]]
print("| variant | templates | negatives | " + " | ".join(f"{q} AUC (top 5 %)" for q in qs) + " | s a map |")
print("|---|---|---|" + "---:|" * len(qs) + "---:|")
for name, r in rows:
    cells = [f"{q['mean_auc']:.3f} ({q['top5_towns']}/{len(q['towns'])})" for q in r["queries"]]
    print(f"| {name} | {' ; '.join(r['templates'])} | {', '.join(r['negatives']) or '-'} | " + " | ".join(cells) + f" | {r['mean_belief_s']:.2f} |")
PY
