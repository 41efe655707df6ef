"""Pose captioner: humanoid states -> activations of a fixed set of short phrases ("posecodes").

Every phrase is a soft threshold (a logistic of width ``scale``) on a geometric quantity of the
canonical 15-body humanoid, combined by products (AND) and ``1 - x`` (NOT); all batched torch,
no per-world Python loop. Quantities are taken in the *hip heading frame*: origin under the
pelvis, x forward (perpendicular to the hip line, horizontal), y to the character's left, z up;
the heading comes from the hips, not the pelvis rotation, so it is defined when lying down too.
Heights are absolute (floor at z = 0). Units: m, rad, m/s, rad/s.

The soft edges make the reward built on these phrases continuous in the pose (a hard threshold
gives a flat reward with steps). The phrase texts are written to describe the geometry, not to
match any evaluation instruction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import torch
from torch import Tensor

__all__ = ["BODY_NAMES", "Phrase", "PoseQuantities", "PoseCaptioner", "pose_quantities"]

BODY_NAMES = ("pelvis", "torso", "head", "right_upper_arm", "right_lower_arm", "right_hand", "left_upper_arm",
              "left_lower_arm", "left_hand", "right_thigh", "right_shin", "right_foot", "left_thigh", "left_shin",
              "left_foot")  # fmt: skip
"""The asset's body order (body origins: shoulder, elbow, wrist, hip, knee, ankle joints)."""

DEG = math.pi / 180.0


@dataclass
class PoseQuantities:
    """Geometric quantities of N states, all (N,) unless noted; heading frame (see module doc)."""

    pos: Tensor  # (N, 15, 3) body origins in the heading frame [m], z absolute
    pelvis_z: Tensor
    head_z: Tensor
    lean_forward: Tensor  # pitch of pelvis->head from vertical, + forward [rad]
    lean_left: Tensor  # roll of pelvis->head from vertical, + to the left [rad]
    tilt: Tensor  # angle of pelvis->head from vertical [rad]
    elbow: Tensor  # (N, 2) inner elbow angle, right then left [rad] (pi = straight)
    knee: Tensor  # (N, 2) inner knee angle, right then left [rad]
    vel: Tensor  # (N, 3) root velocity in the heading frame [m/s] (zeros if unknown)
    yaw_rate: Tensor  # (N,) [rad/s], + counter-clockwise seen from above (a left turn)
    has_vel: Tensor  # (N,) 1 where velocities were given, else 0


def _inner_angle(a: Tensor, joint: Tensor, b: Tensor) -> Tensor:
    u = torch.nn.functional.normalize(a - joint, dim=-1, eps=1e-8)
    v = torch.nn.functional.normalize(b - joint, dim=-1, eps=1e-8)
    return torch.acos((u * v).sum(-1).clamp(-1.0, 1.0))


def pose_quantities(body_pos: Tensor, root_lin_vel: Tensor | None = None, root_ang_vel: Tensor | None = None,
                    body_names: Sequence[str] = BODY_NAMES) -> PoseQuantities:  # fmt: skip
    """Compute :class:`PoseQuantities` from body origins (N, 15, 3) [m] world and root velocities (N, 3) world."""
    idx = {n: i for i, n in enumerate(body_names)}
    p = body_pos
    left = p[:, idx["left_thigh"]] - p[:, idx["right_thigh"]]
    yaw = torch.atan2(-left[:, 0], left[:, 1])  # forward = left x up; yaw of forward
    c, s = torch.cos(yaw), torch.sin(yaw)

    def to_heading(v: Tensor) -> Tensor:  # (N, ..., 3) world -> heading frame
        shape = (-1,) + (1,) * (v.dim() - 2)
        cc, ss = c.view(shape), s.view(shape)
        return torch.stack((cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1], v[..., 2]), dim=-1)

    origin = p[:, idx["pelvis"]] * torch.tensor([1.0, 1.0, 0.0], dtype=p.dtype, device=p.device)
    pos = to_heading(p - origin[:, None])
    up = pos[:, idx["head"]] - pos[:, idx["pelvis"]]
    lean_forward = torch.atan2(up[:, 0], up[:, 2])
    lean_left = torch.atan2(up[:, 1], up[:, 2])
    tilt = torch.acos((up[:, 2] / up.norm(dim=-1).clamp_min(1e-8)).clamp(-1.0, 1.0))
    g = lambda names: [idx[n] for n in names]  # noqa: E731
    ua, la, hd = g(("right_upper_arm", "left_upper_arm")), g(("right_lower_arm", "left_lower_arm")), g(("right_hand", "left_hand"))
    th, sh, ft = g(("right_thigh", "left_thigh")), g(("right_shin", "left_shin")), g(("right_foot", "left_foot"))
    n = p.shape[0]
    has_vel = torch.ones(n, dtype=p.dtype, device=p.device) if root_lin_vel is not None else p.new_zeros(n)
    vel = to_heading(root_lin_vel[:, None])[:, 0] if root_lin_vel is not None else p.new_zeros(n, 3)
    yaw_rate = root_ang_vel[:, 2] if root_ang_vel is not None else p.new_zeros(n)
    return PoseQuantities(pos=pos, pelvis_z=pos[:, idx["pelvis"], 2], head_z=pos[:, idx["head"], 2],
                          lean_forward=lean_forward, lean_left=lean_left, tilt=tilt,
                          elbow=_inner_angle(pos[:, ua], pos[:, la], pos[:, hd]),
                          knee=_inner_angle(pos[:, th], pos[:, sh], pos[:, ft]),
                          vel=vel, yaw_rate=yaw_rate, has_vel=has_vel)  # fmt: skip


def _gt(x: Tensor, thr: float, scale: float) -> Tensor:
    """Soft ``x > thr``: logistic of (x - thr) / scale."""
    return torch.sigmoid((x - thr) / scale)


def _lt(x: Tensor, thr: float, scale: float) -> Tensor:
    return torch.sigmoid((thr - x) / scale)


@dataclass(frozen=True)
class Phrase:
    """One posecode: its text, its weight in the agent feature, and its activation (N,) in [0, 1]."""

    text: str
    weight: float
    rule: Callable[[PoseQuantities], Tensor]


R, L = 0, 1  # side index in the (N, 2) quantities
HEAD_TOP = 0.15  # [m] the head body's origin is the neck; its crown is ~0.2 m above
B = {n: i for i, n in enumerate(BODY_NAMES)}


def _z(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 2]


def _x(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 0]


def _y(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 1]


def _hand_above_head(q: PoseQuantities, side: str) -> Tensor:
    return _gt(_z(q, f"{side}_hand") - q.head_z, HEAD_TOP, 0.04)


def _arm_out(q: PoseQuantities, side: str) -> Tensor:
    sign = -1.0 if side == "right" else 1.0
    lateral = sign * (_y(q, f"{side}_hand") - _y(q, f"{side}_upper_arm"))
    level = _lt((_z(q, f"{side}_hand") - _z(q, f"{side}_upper_arm")).abs(), 0.22, 0.04)
    return _gt(lateral, 0.38, 0.04) * level


def _arm_forward(q: PoseQuantities, side: str) -> Tensor:
    k = R if side == "right" else L
    reach = _gt(_x(q, f"{side}_hand") - _x(q, f"{side}_upper_arm"), 0.38, 0.04)
    level = _gt(_z(q, f"{side}_hand") - q.pelvis_z, 0.25, 0.05) * _lt(_z(q, f"{side}_hand") - q.head_z, HEAD_TOP, 0.05)
    return reach * level * _gt(q.elbow[:, k], 140 * DEG, 8 * DEG)


def _foot_lifted(q: PoseQuantities, side: str) -> Tensor:
    other = "left" if side == "right" else "right"
    return _gt(_z(q, f"{side}_foot") - _z(q, f"{other}_foot"), 0.22, 0.04) * _lt(_z(q, f"{other}_foot"), 0.16, 0.04)


def _kick(q: PoseQuantities, side: str) -> Tensor:
    high = _gt(_z(q, f"{side}_foot"), 0.55, 0.06)
    front = _gt(_x(q, f"{side}_foot"), 0.30, 0.06)
    return high * front


def _knee_up(q: PoseQuantities, side: str) -> Tensor:
    knee_high = _gt(_z(q, f"{side}_shin") - q.pelvis_z, -0.12, 0.04) * _lt(_z(q, f"{side}_foot"), 0.55, 0.06)
    return knee_high * _gt(q.pelvis_z, 0.6, 0.04)


def _upright(q: PoseQuantities) -> Tensor:
    return _lt(q.tilt, 25 * DEG, 5 * DEG)


def _squat(q: PoseQuantities) -> Tensor:
    bent = _lt(q.knee.max(dim=1).values, 115 * DEG, 8 * DEG)
    return bent * _lt(q.pelvis_z, 0.62, 0.04) * _lt(q.tilt, 55 * DEG, 8 * DEG) * _gt(q.pelvis_z, 0.25, 0.04)


def _lying(q: PoseQuantities) -> Tensor:
    return _lt(q.pelvis_z, 0.32, 0.04) * _gt(q.tilt, 60 * DEG, 6 * DEG) * _lt(q.head_z, 0.45, 0.05)


def _on_all_fours(q: PoseQuantities) -> Tensor:
    hands_low = _lt(torch.maximum(_z(q, "right_hand"), _z(q, "left_hand")), 0.22, 0.04)
    knees_low = _lt(torch.minimum(_z(q, "right_shin"), _z(q, "left_shin")), 0.22, 0.04)
    return _gt(q.tilt, 50 * DEG, 6 * DEG) * hands_low * knees_low * _gt(q.pelvis_z, 0.25, 0.04)


def _speed(q: PoseQuantities) -> Tensor:
    return q.vel[:, :2].norm(dim=-1)


def _airborne(q: PoseQuantities) -> Tensor:
    low_foot = torch.minimum(_z(q, "right_foot"), _z(q, "left_foot"))
    return _gt(low_foot, 0.24, 0.03) * _gt(q.pelvis_z, 0.6, 0.05)


def _default_phrases() -> list[Phrase]:
    both_up = lambda q: _hand_above_head(q, "right") * _hand_above_head(q, "left")  # noqa: E731
    one_up = lambda q, a, b: _hand_above_head(q, a) * (1 - _hand_above_head(q, b))  # noqa: E731
    ph = [
        Phrase("a person", 0.15, lambda q: torch.ones_like(q.pelvis_z)),
        # arms
        Phrase("both arms raised high above the head", 1.5, both_up),
        Phrase("the right arm raised up above the head", 1.5, lambda q: one_up(q, "right", "left")),
        Phrase("the left arm raised up above the head", 1.5, lambda q: one_up(q, "left", "right")),
        Phrase("both arms stretched out sideways at shoulder height", 1.5,
               lambda q: _arm_out(q, "right") * _arm_out(q, "left")),
        Phrase("the right arm stretched out straight forward", 1.0, lambda q: _arm_forward(q, "right")),
        Phrase("the left arm stretched out straight forward", 1.0, lambda q: _arm_forward(q, "left")),
        Phrase("the hands held together", 0.8,
               lambda q: _lt((q.pos[:, B["right_hand"]] - q.pos[:, B["left_hand"]]).norm(dim=-1), 0.18, 0.03)
               * _gt(torch.minimum(_z(q, "right_hand"), _z(q, "left_hand")) - q.pelvis_z, 0.0, 0.05)),
        Phrase("both elbows tightly bent with fists near the face", 0.8,
               lambda q: _lt(q.elbow.max(dim=1).values, 80 * DEG, 8 * DEG)
               * _gt(torch.minimum(_z(q, "right_hand"), _z(q, "left_hand")) - q.head_z, -0.2, 0.04) * _upright(q)),
        Phrase("arms hanging relaxed at the sides", 0.4,
               lambda q: _lt(torch.maximum(_z(q, "right_hand"), _z(q, "left_hand")) - q.pelvis_z, 0.05, 0.04)
               * _gt(q.elbow.min(dim=1).values, 140 * DEG, 10 * DEG) * _upright(q)),
        Phrase("hands touching the floor", 1.0,
               lambda q: _lt(torch.minimum(_z(q, "right_hand"), _z(q, "left_hand")), 0.15, 0.03)),
        # legs
        Phrase("squatting low with the knees deeply bent", 1.5, _squat),
        Phrase("kneeling with the knees on the floor", 1.2,
               lambda q: _lt(torch.minimum(_z(q, "right_shin"), _z(q, "left_shin")), 0.15, 0.03)
               * _lt(q.tilt, 45 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.25, 0.04)),
        Phrase("sitting on the floor", 1.5,
               lambda q: _lt(q.pelvis_z, 0.3, 0.04) * _lt(q.tilt, 50 * DEG, 6 * DEG) * _gt(q.head_z, 0.45, 0.04)),
        Phrase("both feet off the ground in the air", 1.5, _airborne),
        Phrase("standing on the left foot with the right foot lifted", 1.0, lambda q: _foot_lifted(q, "right")),
        Phrase("standing on the right foot with the left foot lifted", 1.0, lambda q: _foot_lifted(q, "left")),
        Phrase("the right leg swung high in front in a kick", 1.5, lambda q: _kick(q, "right")),
        Phrase("the left leg swung high in front in a kick", 1.5, lambda q: _kick(q, "left")),
        Phrase("the right knee pulled up to hip height", 1.0, lambda q: _knee_up(q, "right")),
        Phrase("the left knee pulled up to hip height", 1.0, lambda q: _knee_up(q, "left")),
        Phrase("the feet set wide apart", 0.7,
               lambda q: _gt((_y(q, "left_foot") - _y(q, "right_foot")).abs(), 0.6, 0.05) * _upright(q)),
        Phrase("a long stride with one foot far ahead of the other", 0.7,
               lambda q: _gt((_x(q, "left_foot") - _x(q, "right_foot")).abs(), 0.7, 0.05)),
        # torso
        Phrase("the upper body leaning slightly forward", 0.8,
               lambda q: _gt(q.lean_forward, 20 * DEG, 4 * DEG) * _lt(q.lean_forward, 50 * DEG, 4 * DEG)
               * _gt(q.pelvis_z, 0.55, 0.04)),
        Phrase("bent over at the waist with the back horizontal", 1.5,
               lambda q: _gt(q.lean_forward, 60 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.6, 0.04)
               * _gt(q.head_z, 0.3, 0.05)),
        Phrase("the upper body arched backward", 1.2, lambda q: _lt(q.lean_forward, -15 * DEG, 4 * DEG)
               * _gt(q.pelvis_z, 0.4, 0.04)),
        Phrase("the upper body tilted sideways to the left", 0.8, lambda q: _gt(q.lean_left, 18 * DEG, 4 * DEG)
               * _gt(q.pelvis_z, 0.5, 0.04)),
        Phrase("the upper body tilted sideways to the right", 0.8, lambda q: _lt(q.lean_left, -18 * DEG, 4 * DEG)
               * _gt(q.pelvis_z, 0.5, 0.04)),
        Phrase("standing up straight", 0.4, lambda q: _upright(q) * _gt(q.pelvis_z, 0.78, 0.03)),
        # whole body
        Phrase("lying down flat on the floor", 2.0, _lying),
        Phrase("on all fours with hands and knees on the ground", 1.5, _on_all_fours),
        Phrase("upside down with the head below the hips", 1.5,
               lambda q: _gt(q.pelvis_z - q.head_z, 0.2, 0.04)),
        # locomotion (zero where no velocity was given)
        Phrase("standing in place", 0.4, lambda q: q.has_vel * _lt(_speed(q), 0.25, 0.05) * _lt(q.yaw_rate.abs(), 1.0, 0.2)
               * _gt(q.pelvis_z, 0.6, 0.04)),
        Phrase("walking forward", 1.2, lambda q: _gt(q.vel[:, 0], 0.45, 0.08) * _lt(_speed(q), 2.0, 0.15)
               * _gt(q.pelvis_z, 0.6, 0.04)),
        Phrase("running fast", 1.5, lambda q: _gt(_speed(q), 2.2, 0.15)),
        Phrase("moving backward", 1.2, lambda q: _lt(q.vel[:, 0], -0.45, 0.08)),
        Phrase("moving sideways", 1.0, lambda q: _gt(q.vel[:, 1].abs(), 0.5, 0.08) * _lt(q.vel[:, 0].abs(), 0.4, 0.08)),
        Phrase("turning to the left", 1.0, lambda q: _gt(q.yaw_rate, 1.5, 0.25)),
        Phrase("turning to the right", 1.0, lambda q: _lt(q.yaw_rate, -1.5, 0.25)),
        Phrase("springing upward", 1.0, lambda q: _gt(q.vel[:, 2], 0.9, 0.1)),
        Phrase("moving low along the ground", 1.0,
               lambda q: _gt(_speed(q), 0.3, 0.06) * _lt(q.pelvis_z, 0.55, 0.04)),
    ]
    return ph


class PoseCaptioner:
    """Fixed vocabulary of :class:`Phrase` posecodes; ``activations`` maps states to (N, P) in [0, 1].

    ``phrases``: texts (P,) in activation-column order; ``weights``: (P,) float32, each phrase's
    weight in the agent feature (specific postures weigh more than generic ones such as
    "standing up straight"). ``body_names``: the body order of ``body_pos`` (default the asset's).
    """

    def __init__(self, phrases: Sequence[Phrase] | None = None, body_names: Sequence[str] = BODY_NAMES):
        self._phrases = list(phrases) if phrases is not None else _default_phrases()
        self.body_names = tuple(body_names)
        missing = set(BODY_NAMES) - set(self.body_names)
        if missing:
            raise ValueError(f"body_names lacks {sorted(missing)}")
        self._perm = [self.body_names.index(n) for n in BODY_NAMES]
        self.phrases: list[str] = [p.text for p in self._phrases]
        self.weights = torch.tensor([p.weight for p in self._phrases], dtype=torch.float32)

    @property
    def num_phrases(self) -> int:
        return len(self._phrases)

    def quantities(self, body_pos: Tensor, root_lin_vel: Tensor | None = None,
                   root_ang_vel: Tensor | None = None) -> PoseQuantities:  # fmt: skip
        return pose_quantities(body_pos[:, self._perm], root_lin_vel, root_ang_vel)

    def activations(self, body_pos: Tensor, body_rot: Tensor | None = None, root_lin_vel: Tensor | None = None,
                    root_ang_vel: Tensor | None = None) -> Tensor:  # fmt: skip
        """(N, P) phrase activations in [0, 1].

        ``body_pos`` (N, 15, 3) [m] world, z up, floor at 0; ``body_rot`` is accepted for interface
        symmetry and unused (the heading comes from the hips); ``root_lin_vel`` [m/s] and
        ``root_ang_vel`` [rad/s] (N, 3) world, optional (locomotion phrases stay 0 without them).
        """
        q = self.quantities(body_pos, root_lin_vel, root_ang_vel)
        return torch.stack([p.rule(q) for p in self._phrases], dim=1)

    def caption(self, body_pos: Tensor, body_rot: Tensor | None = None, root_lin_vel: Tensor | None = None,
                root_ang_vel: Tensor | None = None, threshold: float = 0.5) -> list[list[str]]:  # fmt: skip
        """Readable captions: per world, the phrases with activation > ``threshold`` (for inspection, not the hot path)."""
        act = self.activations(body_pos, body_rot, root_lin_vel, root_ang_vel) > threshold
        return [[self.phrases[j] for j in row.nonzero().flatten().tolist()] for row in act]
