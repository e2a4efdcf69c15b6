#!/usr/bin/env python3
"""Writes the manifest entry of weights/clip-aerial from a train-clip --json report:
python3 scripts/manifest-clip.py REPORT.json (run from the repository root)."""
import hashlib, json, sys
report = json.load(open(sys.argv[1]))
files = {f: open(f"weights/clip-aerial/{f}", "rb").read() for f in ("model.safetensors", "config.json", "tokenizer.json")}
entry = {
    "file": "clip-aerial/model.safetensors",
    "sha256": hashlib.sha256(files["model.safetensors"]).hexdigest(),
    "bytes": len(files["model.safetensors"]),
    "config_sha256": hashlib.sha256(files["config.json"]).hexdigest(),
    "tokenizer_sha256": hashlib.sha256(files["tokenizer.json"]).hexdigest(),
    "parameters": report["n_params"],
    "dtype": "f16",
    "size": report["run"]["size"],
    "made_by": "scripts/train-clip.sh",
    "card": "clip-aerial/MODEL_CARD.md",
    "steps": report["steps"],
    "wall_s": report["wall_s"],
    "final_loss": report["final_loss"],
    "validation": report["validation"],
    "belief": report["belief"],
}
manifest = json.load(open("weights/manifest.json"))
manifest["files"] = [f for f in manifest["files"] if f["file"] != entry["file"]] + [entry]
json.dump(manifest, open("weights/manifest.json", "w"), indent=2)
print(json.dumps(entry, indent=2))
