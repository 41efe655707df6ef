"""How the best-clip screening ranks the clips from 1 start per clip against 4 (session 36): one
instruction, the shipped LLC, 16 CPU worlds, the offline scorer, 20 HLC steps per clip, the screening's
own family of starts (the 4-start screening's starts begin 7 later in that family).

    python scripts/screening_starts.py "sit down, bent torso, legs folded at knees" out.json
"""

from __future__ import annotations

import json
import sys
import time

import torch


def main(text: str, out: str, llc: str | None = None) -> None:
    from anyskill.learning import train_text as tt

    torch.set_num_threads(1)
    env, *_ = tt.build_text_env(text, llc=llc, scorer_kind="offline", clip_checkpoint=None, reward="cosine",
                                early_termination=True, num_envs=16, device="cpu")
    clips, firsts = tt._clip_first_latents(env)
    names = [env.llc.clip_names[int(c)] for c in clips]
    res = {"text": text, "worlds": env.num_envs, "hlc_steps": tt.SCREEN_HLC_STEPS}
    for label, reps, starts in (("one_start", 1, tt.SCREENING_STARTS), ("four_starts", 4, tt.SCREENING_STARTS + 7)):
        t = time.time()
        held = tt._hold_latents(env, firsts.repeat(reps), steps=tt.SCREEN_HLC_STEPS, starts=starts)
        score = held["score_falls_as_zero"].view(reps, len(firsts)).mean(0)
        res[label] = dict(sorted(((n, round(float(s), 2)) for n, s in zip(names, score)), key=lambda x: -x[1]))
        res[label + "_seconds"] = round(time.time() - t, 1)
    one = list(res["one_start"])
    res["four_starts_top5_rank_in_one_start"] = {n: one.index(n) + 1 for n in list(res["four_starts"])[:5]}
    a = torch.tensor([res["one_start"][n] for n in names]); b = torch.tensor([res["four_starts"][n] for n in names])
    res["pearson_one_vs_four"] = round(float(torch.corrcoef(torch.stack([a, b]))[0, 1]), 3)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps({k: v for k, v in res.items() if k not in ("one_start", "four_starts")}))


if __name__ == "__main__":
    main(*sys.argv[1:])
