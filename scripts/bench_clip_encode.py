"""CLIP image-encoder frames/s alone (torch + open_clip only: no Warp, no renderer), as JSON.

The encoder half of bench-render's ``render_and_encode_frames_per_s``, for a machine where Warp is
not installed: random weights (the speed does not depend on them) through ``ClipScorer.encode_images``,
the path train-text takes, under bfloat16 autocast and with the weights cast to bfloat16.

    python scripts/bench_clip_encode.py --batch 1024 4096 --out benchmarks/clip_encode.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def timed(fn, device: torch.device, repeats: int, warmup: int) -> float:
    """Mean seconds per call after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return (time.perf_counter() - start) / repeats


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default="ViT-B-32")
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--out", default=None)
    args = p.parse_args()

    import copy

    import open_clip

    from anyskill.rewards.clip_scorer import ClipScorer

    device = torch.device(args.device)
    torch.backends.cuda.matmul.allow_tf32 = True
    model = open_clip.create_model(args.model, device=device)
    tok = open_clip.get_tokenizer(args.model)
    scorers = {"autocast_bf16": ClipScorer(model, tok, device=device, name=f"{args.model} (random weights)")}
    if device.type == "cuda":
        scorers["pure_bf16"] = ClipScorer(copy.deepcopy(model), tok, device=device, pure_bf16=True)
    rows = []
    for n in args.batch:
        images = torch.rand(n, 224, 224, 3, device=device)  # what the renderer hands over: (N, H, W, 3) in [0, 1]
        row = {"batch": n}
        for name, scorer in scorers.items():
            seconds = timed(lambda: scorer.encode_images(images), device, args.repeats, args.warmup)
            row[f"{name}_frames_per_s"] = round(n / seconds, 1)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"benchmark": "clip_encode", "model": args.model, "device": str(device),
           "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
           "torch": torch.__version__, "open_clip": open_clip.__version__, "repeats": args.repeats, "results": rows}
    print(json.dumps(out, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
