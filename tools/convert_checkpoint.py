#!/usr/bin/env python3
"""Convert a PyTorch checkpoint of the authors' ConditionalTemporalUnet to the safetensors
file diffippo-gpu loads (`--weights`): tensor names are kept (they are the PyTorch module
paths, e.g. `downs.0.0.block1.block.0.weight`), hyper-parameters go into the metadata, one
JSON value per key (dim, dim_mults, time_dim, belief_dim, horizon, n_timesteps, ...; absent
keys mean the authors' defaults, see DESIGN.md).

    python tools/convert_checkpoint.py model.pt weights.safetensors \
        --meta horizon=144 --meta dim_mults=[1,2,4,8] [--dtype f16] [--prefix model.]

Needs `torch` and `safetensors` (pip install torch safetensors). The checkpoint may be a bare
state_dict or a dict holding one under "model", "state_dict" or "ema" (pick with --key).
diffippo-gpu checks every name and shape when it loads the file and names what is missing,
extra or mis-shaped.
"""
import argparse
import json
import sys


def find_state_dict(obj, key):
    if key:
        if key not in obj:
            sys.exit(f"checkpoint has no entry {key!r}; entries: {sorted(obj)[:20]}")
        return obj[key]
    if all(hasattr(v, "shape") for v in obj.values()):
        return obj
    for k in ("ema", "model", "state_dict", "ema_model"):
        if k in obj and isinstance(obj[k], dict):
            return obj[k]
    sys.exit(f"cannot find a state_dict in the checkpoint (entries {sorted(obj)[:20]}); use --key")


def parse_meta(items):
    meta = {}
    for item in items:
        if "=" not in item:
            sys.exit(f"--meta {item!r}: expected key=value")
        k, v = item.split("=", 1)
        try:
            json.loads(v)
        except json.JSONDecodeError:
            sys.exit(f"--meta {k}: {v!r} is not a JSON value")
        meta[k] = v
    return meta


def convert(state, prefix, dtype):
    out = {}
    for name, t in state.items():
        if prefix:
            if not name.startswith(prefix):
                continue
            name = name[len(prefix):]
        if not hasattr(t, "shape"):
            continue
        t = t.detach().cpu().contiguous()
        if t.is_floating_point():
            t = t.half() if dtype == "f16" else t.float()
        out[name] = t
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("out")
    ap.add_argument("--meta", action="append", default=[], help="hyper-parameter key=JSON value")
    ap.add_argument("--dtype", choices=["f32", "f16"], default="f32")
    ap.add_argument("--prefix", default="", help="keep only names with this prefix, stripped")
    ap.add_argument("--key", default="", help="checkpoint entry holding the state_dict")
    a = ap.parse_args()
    import torch
    from safetensors.torch import save_file

    obj = torch.load(a.checkpoint, map_location="cpu", weights_only=True)
    state = find_state_dict(obj, a.key)
    tensors = convert(state, a.prefix, a.dtype)
    if not tensors:
        sys.exit("no tensors left to write (check --prefix/--key)")
    save_file(tensors, a.out, metadata=parse_meta(a.meta))
    print(f"{len(tensors)} tensors -> {a.out}")


if __name__ == "__main__":
    main()
