"""Fit the offline scorer's per-posecode calibration (``anyskill/rewards/scorer_calibration.py``).

    python scripts/fit_scorer_calibration.py [--cv] [--exclude heldout8] [--l2 0.03] [--tau 0.1] [--out PATH]

Fits on the dev set and every held-out set (less ``--exclude``) and writes the calibration file
(default: the shipped ``anyskill/data/posecode_calibration.json``, atomically). ``--cv`` first
scores every set with a calibration fitted on all the *other* sets (leave-one-set-out), beside the
uncalibrated scorer, and stores that in the file too. ``--exclude`` keeps sets out of the fit (and
the CV), to score a new blind set honestly. Prints one JSON object. Needs MiniLM and the motion data.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the checkout, installed or not

from anyskill.atomic_io import write_json_atomic  # noqa: E402
from anyskill.motion import MotionLib  # noqa: E402
from anyskill.rewards.offline_scorer import (CALIBRATION_PATH, DEVSET_PATH, HELDOUT_SETS, OfflineScorer,  # noqa: E402
                                             devset_states, evaluate_devset, load_devset)
from anyskill.rewards.scorer_calibration import calibration_record, fit_calibration  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--l2", type=float, default=0.03)
    ap.add_argument("--tau", type=float, default=0.1)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--cv", action="store_true", help="leave-one-set-out scores before fitting on all")
    ap.add_argument("--exclude", nargs="*", default=[], help="sets kept out of the fit, e.g. heldout8")
    ap.add_argument("--out", default=str(CALIBRATION_PATH))
    args = ap.parse_args()
    torch.set_num_threads(1)
    lib = MotionLib(device="cpu")
    scorer = OfflineScorer(calibration=None)
    paths = {"devset": DEVSET_PATH, **HELDOUT_SETS}
    unknown = set(args.exclude) - set(paths)
    if unknown:
        raise SystemExit(f"--exclude: no such set {sorted(unknown)}; sets are {list(paths)}")
    sets, devsets = {}, {}
    for name, path in paths.items():
        if name in args.exclude:
            continue
        devsets[name] = load_devset(path)
        st = devset_states(lib, devsets[name]["pairs"])
        active = scorer.captioner.activations(st["body_pos"], None, st["root_lin_vel"], st["root_ang_vel"])
        sets[name] = (active, [p["instruction"] for p in devsets[name]["pairs"]])
    fit = dict(l2=args.l2, tau=args.tau, steps=args.steps)
    zero = torch.zeros(scorer.dim)

    def score(name: str) -> list[float]:
        r = evaluate_devset(scorer, lib, devsets[name])
        return [round(r["top1"], 4), round(r["top3"], 4)]

    cv = {}
    if args.cv:
        for held in sets:
            scorer.set_calibration(zero, zero)
            before = score(held)
            w, b, _ = fit_calibration(scorer, {n: v for n, v in sets.items() if n != held}, **fit)
            scorer.set_calibration(w, b)
            cv[held] = {"uncalibrated": before, "calibrated_on_the_others": score(held)}
            print(held, cv[held], file=sys.stderr, flush=True)
        folds = list(cv.values())
        for k in (0, 1):
            cv[f"mean_top{2 * k + 1}"] = {key: round(sum(f[key][k] for f in folds) / len(folds), 4)
                                         for key in ("uncalibrated", "calibrated_on_the_others")}  # fmt: skip
    scorer.set_calibration(zero, zero)
    w, b, history = fit_calibration(scorer, sets, **fit)
    record = calibration_record(scorer.captioner.phrases, w, b, fitted_on=list(sets), **fit,
                                final_loss=round(history[-1], 4), first_loss=round(history[0], 4),
                                leave_one_set_out_top1_top3=cv or None, command=" ".join(["python", *sys.argv]))  # fmt: skip
    write_json_atomic(record, args.out)
    print(json.dumps({k: v for k, v in record.items() if k != "posecodes"}, indent=1))


if __name__ == "__main__":
    main()
