"""Collect runs/text_table/<i>/{scores,baselines}.json into a markdown table and JSON (stdout and <root>/table.json).

Scores are over full-length evaluation episodes (only a fall ends one early): the mean over the
steps alive, and in brackets the sum over the full length with the steps after a fall as 0. "Down at
the end": the share of worlds that fell or lay on the ground (head under 0.5 m) over the last second;
"steps down as 0": the full-length score with the steps on the ground (or after a fall) as 0. A run
trained on a rewrite of its instruction (``train-text --enhance``) is scored against the instruction."""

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
        trained_on = s["text"]
        if "original_text" in s:  # trained on a rewrite (--enhance): the score against the user's words
            s = {**s, **s["original_text"]}
        rows.append({"text": s["text"], "trained_on": trained_on, "trained": s["similarity_score"], "random_latent": b["random_latent_score"],
                     "best_clip_latent": b["best_clip_latent_score"], "best_clip": b["best_clip"],
                     "best_clip_latent_all_starts": b.get("best_clip_latent_score_all_starts"),
                     "trained_falls_as_zero": s.get("similarity_score_falls_as_zero"),
                     "random_latent_falls_as_zero": b.get("random_latent_score_falls_as_zero"),
                     "best_clip_latent_all_starts_falls_as_zero": b.get("best_clip_latent_score_all_starts_falls_as_zero"),
                     "random_fall_rate": b["random_latent_fall_rate"],
                     "best_clip_fall_rate_all_starts": b.get("best_clip_latent_fall_rate_all_starts"),
                     "trained_down_as_zero": s.get("similarity_score_down_as_zero"),
                     "random_latent_down_as_zero": b.get("random_latent_score_down_as_zero"),
                     "best_clip_latent_all_starts_down_as_zero": b.get("best_clip_latent_score_all_starts_down_as_zero"),
                     "time_down": s.get("time_down"), "fall_head_height": b.get("fall_head_height", 0.15),
                     "down_rate": s.get("down_rate"), "random_down_rate": b.get("random_latent_down_rate"),
                     "best_clip_down_rate_all_starts": b.get("best_clip_latent_down_rate_all_starts"),
                     "fall_rate": s["fall_rate"], "episode_hlc_steps": s["mean_episode_length_hlc_steps"],
                     "trained_drop_rule": s.get("similarity_score_drop_rule"),
                     "episode_hlc_steps_drop_rule": s.get("mean_episode_length_hlc_steps_drop_rule"),
                     "worlds": s["num_worlds"], "scorer": s["scorer"], "scene": b.get("scene")})
    print("| instruction | trained HLC | random latents | best clip latent from every start (clip) "
          "| best clip, one-world screening | fall rate: trained / random / best clip "
          "| down at the end (fell or lying): trained / random / best clip "
          "| score with the steps down as 0: trained / random / best clip |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")

    def pair(a, b):  # score over the steps alive (score with the steps after a fall as 0)
        return f"{a:.1f}" if b is None else f"{a:.1f} ({b:.1f})"

    for r in rows:
        every = "-" if r["best_clip_latent_all_starts"] is None else pair(r["best_clip_latent_all_starts"],
                                                                         r["best_clip_latent_all_starts_falls_as_zero"])
        falls = f"{r['fall_rate']:.2f} / {r['random_fall_rate']:.2f} / " + (
            "-" if r["best_clip_fall_rate_all_starts"] is None else f"{r['best_clip_fall_rate_all_starts']:.2f}")
        rates = [r["down_rate"], r["random_down_rate"], r["best_clip_down_rate_all_starts"]]
        downs = " / ".join("-" if v is None else f"{v:.2f}" for v in rates)  # runs from before session 16: -
        zeros = [r["trained_down_as_zero"], r["random_latent_down_as_zero"], r["best_clip_latent_all_starts_down_as_zero"]]
        zeros = " / ".join("-" if v is None else f"{v:.1f}" for v in zeros)
        where = f" (scene: {r['scene']})" if r["scene"] else ""
        print(f"| {r['text']}{where} | {pair(r['trained'], r['trained_falls_as_zero'])} "
              f"| {pair(r['random_latent'], r['random_latent_falls_as_zero'])} "
              f"| {every} ({r['best_clip'].removesuffix('.npz')}) | {r['best_clip_latent']:.1f} | {falls} | {downs} | {zeros} |")
    (Path(root) / "table.json").write_text(json.dumps(rows, indent=2) + "\n")


if __name__ == "__main__":
    main(*sys.argv[1:])
