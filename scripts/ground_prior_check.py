"""What ``--reward ground_prior`` changes in the offline scorer's ranking (anyskill/rewards/variants.py).

    python scripts/ground_prior_check.py poses [EPS ...]   # bodies laid on their back, against texts
    python scripts/ground_prior_check.py cv EPS            # leave-one-set-out top-1 with the prior in every text

``poses``: every clip frame that reaches forward with both arms (head over 1.2 m, not lying) is pitched 90 deg
back about its pelvis onto the floor, so its arms point at the sky (the pose of the best world of a GPU run of
"raise two arms" on the 30-minute LLC); prints the mean similarity of the standing and the laid frames to a few
texts for each EPS (0: the scorer as shipped). ``cv``: ``fit_scorer_calibration.py --cv`` with each text vector
given the prior (ground posecodes the text does not ask for at -EPS |f|) before it is normalised, writing its
calibration to /tmp/calibration_ground_EPS.json, not the shipped file. Needs MiniLM and the motion data.
"""

from __future__ import annotations

import math
import runpy
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the checkout, installed or not

from anyskill.rewards import offline_scorer as osc  # noqa: E402
from anyskill.rewards.variants import ground_posecodes, with_ground_prior  # noqa: E402

_plain_clause_vector = osc.OfflineScorer.clause_vector


def with_prior(eps: float) -> None:
    """Give every text vector of OfflineScorer the ground prior of weight ``eps`` (0: as shipped)."""

    def clause_vector(self, emb, keep, bias):
        v = _plain_clause_vector(self, emb, keep, bias)
        return v if eps == 0 else with_ground_prior(v, ground_posecodes(self), eps)  # the reward's own rule

    osc.OfflineScorer.clause_vector = clause_vector


def laid_on_back(p: torch.Tensor) -> torch.Tensor:
    """(N, 15, 3) body positions pitched 90 deg back about the pelvis (forward: towards the hands), feet-end on
    the floor (lowest body 0.06 m up)."""
    c = p - p[:, :1]
    f = p[:, 5] + p[:, 8] - 2 * p[:, 0]  # the hands from the pelvis (canonical order: 5, 8 are the hands)
    f[:, 2] = 0
    f = torch.nn.functional.normalize(f, dim=-1)
    k = torch.stack([-f[:, 1], f[:, 0], torch.zeros_like(f[:, 0])], -1)[:, None, :].expand_as(c)  # the lateral axis
    a = -math.pi / 2  # Rodrigues: forward -> up
    out = c * math.cos(a) + torch.cross(k, c, dim=-1) * math.sin(a) + k * (k * c).sum(-1, keepdim=True) * (1 - math.cos(a))
    out[..., 2] -= out[..., 2].min(dim=1, keepdim=True).values - 0.06
    out[..., :2] += p[:, :1, :2]
    return out


def poses(eps_list: list[float]) -> None:
    from anyskill.motion import MotionLib

    lib = MotionLib(device="cpu")
    scorer = osc.OfflineScorer()
    ix = {n: i for i, n in enumerate(scorer.captioner.phrases)}
    pos = torch.cat([lib.clip_frames(c).body_pos for c in range(lib.num_clips)])
    act = scorer.captioner.activations(pos, None, None, None)
    standing = pos[(act[:, ix["reaching forward with both arms"]] > 0.5) & (act[:, ix["lying on the floor"]] < 0.1)
                   & (pos[:, 2, 2] > 1.2)]
    laid = laid_on_back(standing)
    a = scorer.captioner.activations(laid, None, None, None)
    print(f"{len(standing)} frames; laid: lying {float(a[:, ix['lying on the floor']].mean()):.2f}, both arms above "
          f"the head {float(a[:, ix['raising both arms above the head']].mean()):.2f}")
    texts = ["raise two arms", "raise both arms", "reach forward with both arms", "lie on your back", "lie down", "sit down"]
    for eps in eps_list:
        with_prior(eps)
        tf = scorer.text_features(texts)
        up = scorer.similarity(scorer.features_from_state(standing), tf).mean(0)
        down = scorer.similarity(scorer.features_from_state(laid), tf).mean(0)
        print(f"eps {eps}: " + "; ".join(f"{t!r} standing {100 * x:.1f} laid {100 * y:.1f}"
                                         for t, x, y in zip(texts, up.tolist(), down.tolist())))


def main() -> None:
    torch.set_num_threads(2)
    if len(sys.argv) < 2 or sys.argv[1] not in ("poses", "cv"):
        raise SystemExit(__doc__)
    if sys.argv[1] == "poses":
        poses([float(e) for e in sys.argv[2:]] or [0.0, 0.3])
        return
    if len(sys.argv) != 3:
        raise SystemExit("ground_prior_check.py cv EPS")
    eps = float(sys.argv[2])
    with_prior(eps)
    sys.argv = ["fit_scorer_calibration.py", "--cv", "--out", f"/tmp/calibration_ground_{eps}.json"]
    runpy.run_path(str(ROOT / "scripts" / "fit_scorer_calibration.py"), run_name="__main__")


if __name__ == "__main__":
    main()
