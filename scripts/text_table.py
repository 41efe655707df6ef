"""Collect runs/text_table/<i>/{scores,baselines}.json into a markdown table and JSON (stdout and <root>/table.json)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(root: str = "runs/text_table") -> None:
    rows = []
    for d in sorted(p for p in Path(root).iterdir() if p.is_dir()):
        scores, base = d / "scores.json", d / "baselines.json"
        if not (scores.is_file() and base.is_file()):
            print(f"skipping {d}: scores.json or baselines.json missing", file=sys.stderr)
            continue
        s, b = json.loads(scores.read_text()), json.loads(base.read_text())
        rows.append({"text": s["text"], "trained": s["similarity_score"], "random_latent": b["random_latent_score"],
                     "best_clip_latent": b["best_clip_latent_score"], "best_clip": b["best_clip"],
                     "fall_rate": s["fall_rate"], "episode_hlc_steps": s["mean_episode_length_hlc_steps"],
                     "worlds": s["num_worlds"], "scorer": s["scorer"]})
    print("| instruction | trained HLC | random latents | best single clip latent (clip) | HLC episode (HLC steps) | HLC fall rate |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['text']} | {r['trained']:.2f} | {r['random_latent']:.2f} | {r['best_clip_latent']:.2f} "
              f"({r['best_clip'].removesuffix('.npz')}) | {r['episode_hlc_steps']:.0f} | {r['fall_rate']:.2f} |")
    (Path(root) / "table.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
