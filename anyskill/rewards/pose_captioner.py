"""Pose captioner: humanoid states -> activations of a fixed set of short phrases ("posecodes").

Every phrase is a soft threshold (a logistic of width ``scale``) on a geometric quantity of the
canonical 15-body humanoid, combined by products (AND) and ``1 - x`` (NOT); all batched torch,
no per-world Python loop. Quantities are taken in the *hip heading frame*: origin under the
pelvis, x forward (perpendicular to the hip line, horizontal), y to the character's left, z up;
the heading comes from the hips, not the pelvis rotation, so it is defined when lying down too.
Heights are measured from :data:`HEIGHT_ZERO` above the floor, about where a flat foot's ankle is (a
standing foot's origin is near 0). Units: m, rad, m/s, rad/s.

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

__all__ = ["HEIGHT_ZERO", "BODY_NAMES", "Phrase", "PoseQuantities", "PoseCaptioner", "pose_quantities", "object_phrases"]

BODY_NAMES = ("pelvis", "torso", "head", "right_upper_arm", "right_lower_arm", "right_hand", "left_upper_arm",
              "left_lower_arm", "left_hand", "right_thigh", "right_shin", "right_foot", "left_thigh", "left_shin",
              "left_foot")  # fmt: skip
"""The asset's body order (body origins: shoulder, elbow, wrist, hip, knee, ankle joints)."""

DEG = math.pi / 180.0
HEIGHT_ZERO = 0.049
"""[m] The zero of the captioner's heights: what ``MotionLib`` lifts the shipped clips by (``ground_lift``:
the foot's 5 cm clearance less the 1 mm their ankles rested at). The thresholds below were written on the
clips as they came, feet inside the floor; measured from here they see the heights they were written for,
on the lifted clips and on the simulated humanoid alike."""


@dataclass
class PoseQuantities:
    """Geometric quantities of N states, all (N,) unless noted; heading frame (see module doc)."""

    pos: Tensor  # (N, 15, 3) body origins in the heading frame [m], z absolute
    pelvis_z: Tensor
    head_z: Tensor
    lean_forward: Tensor  # pitch of pelvis->head from vertical, + forward [rad]
    lean_left: Tensor  # angle of pelvis->head out of the sagittal plane, + to the left [rad]
    tilt: Tensor  # angle of pelvis->head from vertical [rad]
    elbow: Tensor  # (N, 2) inner elbow angle, right then left [rad] (pi = straight)
    knee: Tensor  # (N, 2) inner knee angle, right then left [rad]
    vel: Tensor  # (N, 3) root velocity in the heading frame [m/s] (zeros if unknown)
    yaw_rate: Tensor  # (N,) [rad/s], + counter-clockwise seen from above (a left turn)
    has_vel: Tensor  # (N,) 1 where velocities were given, else 0
    obj: object = None  # anyskill.scene.ObjectQuantities of a scene's object, or None


def _inner_angle(a: Tensor, joint: Tensor, b: Tensor) -> Tensor:
    u = torch.nn.functional.normalize(a - joint, dim=-1, eps=1e-8)
    v = torch.nn.functional.normalize(b - joint, dim=-1, eps=1e-8)
    return torch.acos((u * v).sum(-1).clamp(-1.0, 1.0))


def pose_quantities(body_pos: Tensor, root_lin_vel: Tensor | None = None, root_ang_vel: Tensor | None = None,
                    body_names: Sequence[str] = BODY_NAMES, scene_object=None) -> PoseQuantities:  # fmt: skip
    """Compute :class:`PoseQuantities` from body origins (N, 15, 3) [m] world and root velocities (N, 3) world
    (and, with a :class:`~anyskill.scene.SceneObject`, the object's quantities from its current state)."""
    idx = {n: i for i, n in enumerate(body_names)}
    p = body_pos
    left = p[:, idx["left_thigh"]] - p[:, idx["right_thigh"]]
    yaw = torch.atan2(-left[:, 0], left[:, 1])  # forward = left x up; yaw of forward
    c, s = torch.cos(yaw), torch.sin(yaw)

    def to_heading(v: Tensor) -> Tensor:  # (N, ..., 3) world -> heading frame
        shape = (-1,) + (1,) * (v.dim() - 2)
        cc, ss = c.view(shape), s.view(shape)
        return torch.stack((cc * v[..., 0] + ss * v[..., 1], -ss * v[..., 0] + cc * v[..., 1], v[..., 2]), dim=-1)

    origin = torch.nn.functional.pad(p[:, idx["pelvis"], :2], (0, 1), value=HEIGHT_ZERO)  # under the pelvis, ankle high
    pos = to_heading(p - origin[:, None])
    up = pos[:, idx["head"]] - pos[:, idx["pelvis"]]
    lean_forward = torch.atan2(up[:, 0], up[:, 2])
    lean_left = torch.asin((up[:, 1] / up.norm(dim=-1).clamp_min(1e-8)).clamp(-1.0, 1.0))  # out of the sagittal plane
    tilt = torch.acos((up[:, 2] / up.norm(dim=-1).clamp_min(1e-8)).clamp(-1.0, 1.0))
    g = lambda part: torch.stack((pos[:, idx[f"right_{part}"]], pos[:, idx[f"left_{part}"]]), dim=1)  # noqa: E731  (N, 2, 3)
    ua, la, hd, th, sh, ft = (g(part) for part in ("upper_arm", "lower_arm", "hand", "thigh", "shin", "foot"))
    n = p.shape[0]
    has_vel = torch.ones(n, dtype=p.dtype, device=p.device) if root_lin_vel is not None else p.new_zeros(n)
    vel = to_heading(root_lin_vel[:, None])[:, 0] if root_lin_vel is not None else p.new_zeros(n, 3)
    yaw_rate = root_ang_vel[:, 2] if root_ang_vel is not None else p.new_zeros(n)
    obj = None
    if scene_object is not None:
        canonical = p if tuple(body_names) == BODY_NAMES else p[:, [idx[b] for b in BODY_NAMES]]
        obj = scene_object.quantities(canonical, root_lin_vel, lambda v: to_heading((v - origin)[:, None])[:, 0])
    return PoseQuantities(pos=pos, pelvis_z=pos[:, idx["pelvis"], 2], head_z=pos[:, idx["head"], 2],
                          lean_forward=lean_forward, lean_left=lean_left, tilt=tilt,
                          elbow=_inner_angle(ua, la, hd), knee=_inner_angle(th, sh, ft),
                          vel=vel, yaw_rate=yaw_rate, has_vel=has_vel, obj=obj)  # fmt: skip


def _gt(x: Tensor, thr: float, scale: float) -> Tensor:
    """Soft ``x > thr``: logistic of (x - thr) / scale."""
    return torch.sigmoid((x - thr) / scale)


def _lt(x: Tensor, thr: float, scale: float) -> Tensor:
    return torch.sigmoid((thr - x) / scale)


@dataclass(frozen=True)
class Phrase:
    """One posecode: its texts (a canonical description, then synonyms), its weight in the agent feature,
    and its activation rule, (PoseQuantities) -> (N,) in [0, 1]. The posecode's embedding is the
    normalised mean of its texts' embeddings, so no single wording decides what it matches."""

    texts: tuple[str, ...]
    weight: float
    rule: Callable[[PoseQuantities], Tensor]
    direction: str | None = None  # "left" / "right" / "forward" / "backward", matched to the text's direction words
    vertical: str | None = None  # "up" / "down" where height is the point of the pose, matched to the text's up / down words


R, L = 0, 1  # side index in the (N, 2) quantities
HEAD_TOP = 0.15  # [m] the head body's origin is the neck; its crown is ~0.2 m above
B = {n: i for i, n in enumerate(BODY_NAMES)}


def _z(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 2]


def _x(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 0]


def _y(q: PoseQuantities, name: str) -> Tensor:
    return q.pos[:, B[name], 1]


def _outward(q: PoseQuantities, side: str, body: str) -> Tensor:
    """How far ``body`` is out to ``side`` of the pelvis [m] (+ away from the midline on that side)."""
    return (-1.0 if side == "right" else 1.0) * _y(q, body)


def _hand_above_head(q: PoseQuantities, side: str) -> Tensor:
    """The hand above the head and above its shoulder: leaning into a punch with the shoulders raised
    puts a fist level with the shoulder 0.18 m above the head body's origin (the neck)."""
    hand = _z(q, f"{side}_hand")
    return _gt(hand - q.head_z, HEAD_TOP, 0.04) * _gt(hand - _z(q, f"{side}_upper_arm"), 0.15, 0.04)


def _arm_out(q: PoseQuantities, side: str) -> Tensor:
    lateral = _outward(q, side, f"{side}_hand") - _outward(q, side, f"{side}_upper_arm")
    level = _lt((_z(q, f"{side}_hand") - _z(q, f"{side}_upper_arm")).abs(), 0.22, 0.04)
    return _gt(lateral, 0.38, 0.04) * level


def _arm_forward(q: PoseQuantities, side: str) -> Tensor:
    k = _side_index(side)
    reach = _gt(_x(q, f"{side}_hand") - _x(q, f"{side}_upper_arm"), 0.38, 0.04)
    level = _gt(_z(q, f"{side}_hand") - q.pelvis_z, 0.25, 0.05) * _lt(_z(q, f"{side}_hand") - q.head_z, HEAD_TOP, 0.05)
    return reach * level * _gt(q.elbow[:, k], 140 * DEG, 8 * DEG)


def _other(side: str) -> str:
    return "left" if side == "right" else "right"


def _side_index(side: str) -> int:
    """Column of ``side`` in the (N, 2) right/left quantities (elbow, knee)."""
    return R if side == "right" else L


def _slow(q: PoseQuantities, below: float = 0.6) -> Tensor:
    """Under ``below`` m/s: a pose held, not a stride (no velocity given counts as slow)."""
    return _lt(_speed(q), below, 0.1)


def _foot_lifted(q: PoseQuantities, side: str) -> Tensor:
    """One foot off the floor while the other stands: 0.22 m up, or 0.1 m while slow. People balancing
    on one leg in the clips hold the free foot only 0.1-0.2 m up; a walking swing foot is as high."""
    other = _other(side)
    up = _z(q, f"{side}_foot") - _z(q, f"{other}_foot")
    lifted = torch.maximum(_gt(up, 0.22, 0.04), _gt(up, 0.1, 0.03) * _slow(q))
    return lifted * _lt(_z(q, f"{other}_foot"), 0.16, 0.04)


def _kick(q: PoseQuantities, side: str) -> Tensor:
    other = _other(side)
    k = _side_index(side)
    high = _gt(_z(q, f"{side}_foot"), 0.55, 0.06)  # a foot this high is a kick, whatever its direction
    return high * _gt(_z(q, f"{side}_foot") - _z(q, f"{other}_foot"), 0.3, 0.05) * _gt(q.knee[:, k], 110 * DEG, 8 * DEG)


def _knee_up(q: PoseQuantities, side: str) -> Tensor:
    k = _side_index(side)
    knee_high = _gt(_z(q, f"{side}_shin") - q.pelvis_z, -0.18, 0.04) * _lt(q.knee[:, k], 110 * DEG, 8 * DEG)
    return knee_high * _gt(q.pelvis_z, 0.6, 0.04)


def _upright(q: PoseQuantities) -> Tensor:
    return _lt(q.tilt, 25 * DEG, 5 * DEG)


def _torso_up(q: PoseQuantities) -> Tensor:
    """Pelvis-to-head within ~50 deg of vertical: seated or mid-jump, not lying or inverted."""
    return _lt(q.tilt, 50 * DEG, 6 * DEG)


def _squat(q: PoseQuantities) -> Tensor:
    bent = _lt(q.knee.max(dim=1).values, 115 * DEG, 8 * DEG)
    knees_off_floor = _gt(torch.minimum(_z(q, "right_shin"), _z(q, "left_shin")), 0.15, 0.03)
    low = _lt(q.pelvis_z, 0.62, 0.04) * _gt(q.pelvis_z, 0.25, 0.04)
    return bent * knees_off_floor * low * _lt(q.tilt, 55 * DEG, 8 * DEG)


def _lying(q: PoseQuantities) -> Tensor:
    return _lt(q.pelvis_z, 0.32, 0.04) * _gt(q.tilt, 60 * DEG, 6 * DEG) * _lt(q.head_z, 0.45, 0.05)


def _on_all_fours(q: PoseQuantities) -> Tensor:
    hr, hl = _z(q, "right_hand"), _z(q, "left_hand")
    hands_low = _lt(torch.minimum(hr, hl), 0.2, 0.04) * _lt(torch.maximum(hr, hl), 0.4, 0.05)  # one may be mid-step
    return _gt(q.tilt, 50 * DEG, 6 * DEG) * hands_low * _gt(q.pelvis_z, 0.25, 0.04) * _lt(q.pelvis_z, 0.65, 0.04)


def _speed(q: PoseQuantities) -> Tensor:
    return q.vel[:, :2].norm(dim=-1)


def _airborne(q: PoseQuantities) -> Tensor:
    """Both feet up with the body upright: a jump, not legs thrown up from the floor."""
    low_foot = torch.minimum(_z(q, "right_foot"), _z(q, "left_foot"))
    return _gt(low_foot, 0.24, 0.03) * _gt(q.pelvis_z, 0.6, 0.05) * _torso_up(q)


def _hands_min_z(q: PoseQuantities) -> Tensor:
    return torch.minimum(_z(q, "right_hand"), _z(q, "left_hand"))


def _hands_max_z(q: PoseQuantities) -> Tensor:
    return torch.maximum(_z(q, "right_hand"), _z(q, "left_hand"))


def _hand_above_shoulder(q: PoseQuantities) -> Tensor:
    """Either hand clearly above its shoulder: the pose of a wave (a pose scorer cannot see the waving)."""
    up = lambda side: _gt(_z(q, f"{side}_hand") - _z(q, f"{side}_upper_arm"), 0.1, 0.04)  # noqa: E731
    return torch.maximum(up("right"), up("left")) * _gt(q.pelvis_z, 0.5, 0.05)


def _hand_gap(q: PoseQuantities) -> Tensor:
    return (q.pos[:, B["right_hand"]] - q.pos[:, B["left_hand"]]).norm(dim=-1)


def _hands_together(q: PoseQuantities) -> Tensor:
    return _lt(_hand_gap(q), 0.18, 0.03) * _gt(_hands_min_z(q) - q.pelvis_z, 0.0, 0.05)


def _fists_up(q: PoseQuantities) -> Tensor:
    bent = _lt(q.elbow.max(dim=1).values, 80 * DEG, 8 * DEG)
    return bent * _gt(_hands_min_z(q) - q.head_z, -0.2, 0.04) * _upright(q)


def _arms_down(q: PoseQuantities) -> Tensor:
    straight = _gt(q.elbow.min(dim=1).values, 140 * DEG, 10 * DEG)
    return _lt(_hands_max_z(q) - q.pelvis_z, 0.05, 0.04) * straight * _upright(q)


def _kneel(q: PoseQuantities) -> Tensor:
    knee_down = _lt(torch.minimum(_z(q, "right_shin"), _z(q, "left_shin")), 0.15, 0.03)
    return knee_down * _lt(q.tilt, 45 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.25, 0.04)


def _sit(q: PoseQuantities) -> Tensor:
    return _lt(q.pelvis_z, 0.3, 0.04) * _torso_up(q) * _gt(q.head_z, 0.45, 0.04)


def _plank(q: PoseQuantities) -> Tensor:
    legs_straight = _gt(q.knee.min(dim=1).values, 145 * DEG, 8 * DEG)
    hands_down = _lt(_hands_min_z(q), 0.15, 0.03)
    return _gt(q.tilt, 65 * DEG, 6 * DEG) * hands_down * legs_straight * _lt(q.pelvis_z, 0.6, 0.05)


def _lean_forward(q: PoseQuantities) -> Tensor:
    lean = _gt(q.lean_forward, 20 * DEG, 4 * DEG) * _lt(q.lean_forward, 50 * DEG, 4 * DEG)
    return lean * _gt(q.pelvis_z, 0.55, 0.04)


def _bend_over(q: PoseQuantities) -> Tensor:
    return _gt(q.lean_forward, 60 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.6, 0.04) * _gt(q.head_z, 0.3, 0.05)


def _lean_back(q: PoseQuantities) -> Tensor:
    return _lt(q.lean_forward, -15 * DEG, 4 * DEG) * _gt(q.pelvis_z, 0.4, 0.04)


def _lean_side(q: PoseQuantities, side: str) -> Tensor:
    roll = q.lean_left if side == "left" else -q.lean_left
    return _gt(roll, 18 * DEG, 4 * DEG) * _gt(q.pelvis_z, 0.5, 0.04)


def _still(q: PoseQuantities) -> Tensor:
    return q.has_vel * _lt(_speed(q), 0.25, 0.05) * _lt(q.yaw_rate.abs(), 1.0, 0.2) * _gt(q.pelvis_z, 0.6, 0.04)


def _walk_forward(q: PoseQuantities) -> Tensor:
    return _gt(q.vel[:, 0], 0.45, 0.08) * _lt(_speed(q), 2.0, 0.15) * _gt(q.pelvis_z, 0.6, 0.04)


def _sideways(q: PoseQuantities, side: str | None = None) -> Tensor:
    """Moving sideways, to ``side`` if given (the heading frame's +y is the left)."""
    lateral = q.vel[:, 1].abs() if side is None else q.vel[:, 1] * (1.0 if side == "left" else -1.0)
    return _gt(lateral, 0.5, 0.08) * _lt(q.vel[:, 0].abs(), 0.4, 0.08)


def _twist(q: PoseQuantities) -> Tensor:
    """Yaw of the shoulder line from the hip line [rad], 0..pi/2 (the heading frame's y axis is the hip line)."""
    sh = q.pos[:, B["left_upper_arm"], :2] - q.pos[:, B["right_upper_arm"], :2]
    return torch.atan2(sh[:, 0].abs(), sh[:, 1].abs())


def _hands_together_to_one_side(q: PoseQuantities) -> Tensor:
    """Both hands close together and away from the body's midline: a grip on a club, bat or racket."""
    mid = 0.5 * (_y(q, "right_hand") + _y(q, "left_hand"))
    return _lt(_hand_gap(q), 0.2, 0.03) * _gt(mid.abs(), 0.25, 0.04)


def _on_hands_feet_up(q: PoseQuantities) -> Tensor:
    feet = torch.maximum(_z(q, "right_foot"), _z(q, "left_foot"))
    return _lt(_hands_min_z(q), 0.15, 0.03) * _gt(feet - q.pelvis_z, 0.1, 0.05)


def _arm_drawn_back(q: PoseQuantities, side: str) -> Tensor:
    behind = _gt(_x(q, f"{side}_upper_arm") - _x(q, f"{side}_hand"), 0.2, 0.04)
    return behind * _gt(_z(q, f"{side}_hand") - _z(q, f"{side}_upper_arm"), 0.0, 0.05)


def _elbow_at_shoulder(q: PoseQuantities, side: str) -> Tensor:
    k = _side_index(side)
    level = _lt((_z(q, f"{side}_lower_arm") - _z(q, f"{side}_upper_arm")).abs(), 0.08, 0.03)
    return level * _lt(q.elbow[:, k], 100 * DEG, 8 * DEG)


def _one_arm_out(q: PoseQuantities, side: str) -> Tensor:
    return _arm_out(q, side) * (1 - _arm_out(q, _other(side)))


def _punch(q: PoseQuantities, side: str) -> Tensor:
    """One fist driven forward at shoulder height, the other elbow bent. Boxing clips punch with the
    elbow at 100-125 deg and the torso leaning into it (15-30 deg), so neither a straight arm nor an
    upright body is asked for (both were, and the punch posecode almost never fired)."""
    k, o = _side_index(side), _side_index(_other(side))
    reach = _gt(_x(q, f"{side}_hand") - _x(q, f"{side}_upper_arm"), 0.36, 0.04)
    level = _lt((_z(q, f"{side}_hand") - _z(q, f"{side}_upper_arm")).abs(), 0.18, 0.04)
    arms = _gt(q.elbow[:, k], 100 * DEG, 8 * DEG) * _lt(q.elbow[:, o], 100 * DEG, 10 * DEG)
    return reach * level * arms * _lt(q.tilt, 40 * DEG, 6 * DEG)


def _lunge(q: PoseQuantities) -> Tensor:
    """Feet far apart front to back, the front knee bent, hips lowered."""
    front_right = _x(q, "right_foot") > _x(q, "left_foot")
    front_knee = torch.where(front_right, q.knee[:, R], q.knee[:, L])
    apart = _gt((_x(q, "left_foot") - _x(q, "right_foot")).abs(), 0.6, 0.05)
    return apart * _lt(front_knee, 135 * DEG, 8 * DEG) * _lt(q.pelvis_z, 0.8, 0.04) * _gt(q.pelvis_z, 0.35, 0.04)


def _leg_out_to_side(q: PoseQuantities, side: str) -> Tensor:
    lateral = _outward(q, side, f"{side}_foot") - _outward(q, side, f"{side}_thigh")
    return _gt(lateral, 0.4, 0.05) * _gt(_z(q, f"{side}_foot") - _z(q, f"{_other(side)}_foot"), 0.15, 0.04)


def _heel_behind(q: PoseQuantities, side: str) -> Tensor:
    k = _side_index(side)
    behind = _lt(_x(q, f"{side}_foot") - _x(q, f"{side}_thigh"), -0.15, 0.04)
    up = _z(q, f"{side}_foot") - _z(q, f"{_other(side)}_foot")
    high = _gt(up, 0.25, 0.04) * _lt(q.knee[:, k], 110 * DEG, 8 * DEG)
    held = _gt(up, 0.12, 0.03) * _lt(q.knee[:, k], 125 * DEG, 8 * DEG) * _slow(q)  # a held pose lifts it less
    return behind * torch.maximum(high, held)


def _leg_back(q: PoseQuantities, side: str) -> Tensor:
    """A leg reaching back off the floor while the other stands, held, not stepped through: a walking
    stride's back foot is as far behind at toe-off, so the body must be slow (under 0.8 m/s)."""
    other = _other(side)
    behind = _lt(_x(q, f"{side}_foot") - _x(q, f"{side}_thigh"), -0.35, 0.04)
    raised = _gt(_z(q, f"{side}_foot") - _z(q, f"{other}_foot"), 0.1, 0.03) * _lt(_z(q, f"{other}_foot"), 0.16, 0.04)
    return behind * raised * _slow(q, 0.8)


def _feet_wide(q: PoseQuantities) -> Tensor:
    """The feet more than 0.6 m apart sideways."""
    return _gt((_y(q, "left_foot") - _y(q, "right_foot")).abs(), 0.6, 0.05)


def _side_lunge(q: PoseQuantities, side: str) -> Tensor:
    """Feet far apart sideways, the body lowered over the bent ``side`` knee, the other leg long."""
    k, o = _side_index(side), _side_index(_other(side))
    bent = _lt(q.knee[:, k], 115 * DEG, 8 * DEG) * _gt(q.knee[:, o] - q.knee[:, k], 30 * DEG, 6 * DEG)
    return _feet_wide(q) * bent * _lt(q.pelvis_z, 0.8, 0.04) * _torso_up(q)


def _twist_to(q: PoseQuantities, side: str) -> Tensor:
    """Shoulders turned to one side of the hips (a turn to the left: the right shoulder comes forward)."""
    sh = q.pos[:, B["left_upper_arm"], :2] - q.pos[:, B["right_upper_arm"], :2]
    yaw = torch.atan2(-sh[:, 0], sh[:, 1])  # + counter-clockwise from above: a twist to the left
    yaw = yaw if side == "left" else -yaw
    return _gt(yaw, 30 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.6, 0.04)


def _hand_on_hip(q: PoseQuantities, side: str) -> Tensor:
    """The wrist at the side of the hip, the elbow bent and drawn back or out. Arms hanging loose put the
    wrist lower, the elbow straight and under the shoulder, not behind or beside the wrist."""
    k, hand, elbow = _side_index(side), f"{side}_hand", f"{side}_lower_arm"
    at_hip = _lt((_z(q, hand) - q.pelvis_z).abs(), 0.12, 0.03) * _gt(_outward(q, side, hand), 0.12, 0.03)
    at_hip = at_hip * _lt(_outward(q, side, hand), 0.38, 0.04) * _lt((_x(q, hand) - _x(q, "pelvis")).abs(), 0.2, 0.04)
    elbow_back_or_out = torch.maximum(_x(q, hand) - _x(q, elbow), _outward(q, side, elbow) - _outward(q, side, hand))
    return at_hip * _lt(q.elbow[:, k], 140 * DEG, 8 * DEG) * _gt(elbow_back_or_out, 0.06, 0.02)


def _hands_at_chest(q: PoseQuantities) -> Tensor:
    """Both hands held in front of the chest, below the chin, with the elbows sharply bent and down."""
    out = []
    for side in ("right", "left"):
        k, hand = _side_index(side), f"{side}_hand"
        rise = _z(q, hand) - _z(q, f"{side}_upper_arm")
        level = _gt(rise, -0.28, 0.04) * _lt(rise, -0.02, 0.03)
        front = _gt(_x(q, hand) - _x(q, f"{side}_upper_arm"), 0.06, 0.03)
        elbow_down = _lt(_z(q, f"{side}_lower_arm") - _z(q, f"{side}_upper_arm"), -0.15, 0.04)
        out.append(level * front * elbow_down * _lt(q.elbow[:, k], 80 * DEG, 8 * DEG))
    return out[0] * out[1] * _upright(q)


def _either(rule: Callable[[PoseQuantities, str], Tensor]) -> Callable[[PoseQuantities], Tensor]:
    return lambda q: torch.maximum(rule(q, "right"), rule(q, "left"))


def _default_phrases() -> list[Phrase]:
    """The shipped vocabulary: (texts, weight, rule[, direction]); thresholds in m, rad, m/s, rad/s."""
    both_up = lambda q: _hand_above_head(q, "right") * _hand_above_head(q, "left")  # noqa: E731
    one_up = lambda q, a, b: _hand_above_head(q, a) * (1 - _hand_above_head(q, b))  # noqa: E731
    return [
        Phrase(("a person",), 0.15, lambda q: torch.ones_like(q.pelvis_z)),
        # arms
        Phrase(("raising both arms above the head", "both hands up high", "arms lifted overhead",
                "both arms stretched straight up"), 1.5, both_up, vertical="up"),
        Phrase(("raising the right arm above the head", "right hand up high", "right arm stretched straight up"), 1.5,
               lambda q: one_up(q, "right", "left"), direction="right", vertical="up"),
        Phrase(("raising the left arm above the head", "left hand up high", "left arm stretched straight up"), 1.5,
               lambda q: one_up(q, "left", "right"), direction="left", vertical="up"),
        Phrase(("arms stretched out to the sides", "arms spread wide in a T pose", "arms held out horizontally"), 1.5,
               lambda q: _arm_out(q, "right") * _arm_out(q, "left")),
        Phrase(("reaching straight forward with the right arm", "right arm extended in front"), 1.0,
               lambda q: _arm_forward(q, "right"), direction="right"),
        Phrase(("reaching straight forward with the left arm", "left arm extended in front"), 1.0,
               lambda q: _arm_forward(q, "left"), direction="left"),
        Phrase(("waving a hand in the air", "a hand raised above the shoulder"), 0.6, _hand_above_shoulder, vertical="up"),
        Phrase(("hands clasped together", "holding both hands together"), 0.8, _hands_together),
        Phrase(("fists raised near the face with the elbows bent", "guarding the face with both fists"), 0.8,
               _fists_up),
        Phrase(("arms relaxed at the sides", "arms down by the sides"), 0.4, _arms_down, vertical="down"),
        Phrase(("hands touching the floor", "hands on the ground"), 1.0, lambda q: _lt(_hands_min_z(q), 0.15, 0.03), vertical="down"),
        Phrase(("reaching forward with both arms", "both arms extended straight in front"), 1.2,
               lambda q: _arm_forward(q, "right") * _arm_forward(q, "left")),
        Phrase(("holding both hands together off to one side", "gripping something with both hands beside the body"),
               1.0, _hands_together_to_one_side),
        Phrase(("an arm drawn back behind the body", "winding an arm back"), 0.8, _either(_arm_drawn_back)),
        *[Phrase((f"holding only the {s} arm out to the side", f"{s} arm stretched out sideways"), 1.2,
                 lambda q, s=s: _one_arm_out(q, s), direction=s) for s in ("right", "left")],
        *[Phrase((f"punching forward with the {s} fist", f"throwing a {s} punch"), 1.0,
                 lambda q, s=s: _punch(q, s), direction=s) for s in ("right", "left")],
        Phrase(("a bent elbow raised to shoulder height", "an elbow lifted sideways"), 0.8, _either(_elbow_at_shoulder)),
        Phrase(("hands on the hips", "both hands resting on the hips with the elbows out"), 1.2,
               lambda q: _hand_on_hip(q, "right") * _hand_on_hip(q, "left")),
        Phrase(("both hands held up in front of the chest", "hands tucked up near the chest with the elbows bent"), 1.0,
               _hands_at_chest),
        # legs
        Phrase(("squatting down", "crouching low with bent knees", "a deep knee bend"), 1.5, _squat, vertical="down"),
        Phrase(("kneeling on the floor", "on one or both knees"), 1.2, _kneel, vertical="down"),
        Phrase(("sitting on the floor", "seated on the ground"), 1.5, _sit),
        Phrase(("jumping with both feet off the ground", "in the air mid-jump", "hopping up", "feet off the ground"),
               1.5, _airborne, vertical="up"),
        # one-leg stance, named by the standing leg and, separately, by the raised foot (texts use either)
        Phrase(("standing on the left leg", "balancing on the left foot"), 1.0, lambda q: _foot_lifted(q, "right"),
               direction="left"),
        Phrase(("standing on the right leg", "balancing on the right foot"), 1.0, lambda q: _foot_lifted(q, "left"),
               direction="right"),
        Phrase(("lifting the right foot off the floor", "right leg raised"), 0.8, lambda q: _foot_lifted(q, "right"),
               direction="right", vertical="up"),
        Phrase(("lifting the left foot off the floor", "left leg raised"), 0.8, lambda q: _foot_lifted(q, "left"),
               direction="left", vertical="up"),
        Phrase(("kicking with the right leg", "right foot kicked up high"), 1.5, lambda q: _kick(q, "right"),
               direction="right"),
        Phrase(("kicking with the left leg", "left foot kicked up high"), 1.5, lambda q: _kick(q, "left"),
               direction="left"),
        Phrase(("lifting the right knee high", "right knee raised"), 1.0, lambda q: _knee_up(q, "right"),
               direction="right", vertical="up"),
        Phrase(("lifting the left knee high", "left knee raised"), 1.0, lambda q: _knee_up(q, "left"),
               direction="left", vertical="up"),
        Phrase(("standing with the feet wide apart", "legs spread apart"), 0.7, lambda q: _feet_wide(q) * _upright(q)),
        Phrase(("lunging forward with the front knee bent", "a deep lunge"), 1.2, _lunge),
        *[Phrase((f"a side lunge to the {s}", f"lunging sideways onto the bent {s} knee"), 1.2,
                 lambda q, s=s: _side_lunge(q, s), direction=s) for s in ("right", "left")],
        *[Phrase((f"lifting the {s} leg out to the side", f"{s} leg raised sideways"), 1.0,
                 lambda q, s=s: _leg_out_to_side(q, s), direction=s) for s in ("right", "left")],
        *[Phrase((f"bending the {s} knee to lift the heel behind", f"{s} foot raised up behind the body"), 1.0,
                 lambda q, s=s: _heel_behind(q, s), direction=s) for s in ("right", "left")],
        *[Phrase((f"stretching the {s} leg back behind the body", f"{s} leg extended backward"), 1.0,
                 lambda q, s=s: _leg_back(q, s), direction=s) for s in ("right", "left")],
        Phrase(("taking a long stride", "one foot far in front of the other"), 0.7,
               lambda q: _gt((_x(q, "left_foot") - _x(q, "right_foot")).abs(), 0.7, 0.05)),
        # torso
        Phrase(("leaning forward", "upper body tilted forward"), 0.8, _lean_forward, direction="forward"),
        Phrase(("bending over at the waist", "bowing deeply with the back horizontal", "bending forward"), 1.5,
               _bend_over, direction="forward"),
        Phrase(("leaning back with the back arched", "bending backward", "leaning backward"), 1.2, _lean_back, direction="backward"),
        Phrase(("leaning to the left side", "upper body tilted to the left"), 0.8, lambda q: _lean_side(q, "left"),
               direction="left"),
        Phrase(("leaning to the right side", "upper body tilted to the right"), 0.8, lambda q: _lean_side(q, "right"),
               direction="right"),
        Phrase(("standing up straight", "upright posture"), 0.4, lambda q: _upright(q) * _gt(q.pelvis_z, 0.78, 0.03)),
        Phrase(("in a push-up position", "body held straight and level on the hands"), 1.5, _plank, vertical="down"),
        Phrase(("twisting the shoulders away from the hips", "rotating the upper body"), 0.8,
               lambda q: _gt(_twist(q), 35 * DEG, 6 * DEG) * _gt(q.pelvis_z, 0.6, 0.04)),
        *[Phrase((f"twisting the upper body to the {s}", f"turning the shoulders to the {s}"), 0.8,
                 lambda q, s=s: _twist_to(q, s), direction=s) for s in ("right", "left")],
        # whole body
        Phrase(("lying on the floor", "lying down flat on the ground"), 2.0, _lying, vertical="down"),
        Phrase(("on hands and knees", "on all fours", "crawling position"), 1.5, _on_all_fours, vertical="down"),
        Phrase(("upside down with the head below the hips", "inverted with the legs up"), 1.5,
               lambda q: _gt(q.pelvis_z - q.head_z, 0.2, 0.04)),
        Phrase(("supporting the body on the hands with the feet in the air", "a handstand"), 1.5, _on_hands_feet_up),
        # locomotion (zero where no velocity was given)
        Phrase(("standing still", "staying in place"), 0.4, _still),
        Phrase(("walking forward", "stepping ahead"), 1.2, _walk_forward, direction="forward"),
        Phrase(("running fast", "sprinting"), 1.5, lambda q: _gt(_speed(q), 2.2, 0.15)),
        Phrase(("jogging at an easy pace", "running slowly"), 1.2,
               lambda q: _gt(_speed(q), 1.3, 0.12) * _lt(_speed(q), 2.6, 0.15)),
        Phrase(("moving backward", "walking backwards", "stepping back"), 1.2, lambda q: _lt(q.vel[:, 0], -0.45, 0.08),
               direction="backward"),
        Phrase(("moving sideways", "stepping to the side"), 1.0, _sideways),
        *[Phrase((f"stepping sideways to the {s}", f"sidestepping to the {s}"), 1.0, lambda q, s=s: _sideways(q, s),
                 direction=s) for s in ("right", "left")],
        Phrase(("turning to the left", "rotating to the left"), 0.7, lambda q: _gt(q.yaw_rate, 1.5, 0.25),
               direction="left"),
        Phrase(("turning to the right", "rotating to the right"), 0.7, lambda q: _lt(q.yaw_rate, -1.5, 0.25),
               direction="right"),
        Phrase(("spinning around quickly", "rotating fast in place"), 1.0, lambda q: _gt(q.yaw_rate.abs(), 3.0, 0.4)),
        Phrase(("jumping upward", "taking off upward"), 1.0,
               lambda q: _gt(q.vel[:, 2], 0.9, 0.1) * _torso_up(q), vertical="up"),
        Phrase(("moving low along the ground", "creeping forward low to the floor"), 1.0,
               lambda q: _gt(_speed(q), 0.3, 0.06) * _lt(q.pelvis_z, 0.55, 0.04), vertical="down"),
    ]


def object_phrases(noun: str) -> list[Phrase]:
    """Phrases about a scene's object (``noun``: what texts call it), on :class:`~anyskill.scene.ObjectQuantities`:
    contact by body part, sitting / standing on it, leaning on it, its motion, displacement, lift and
    turn from where it was authored, and the humanoid's place and motion relative to it. Generic:
    the same rules for a ball, a door or a chair; the noun only goes into the texts."""
    n = noun
    o = lambda q: q.obj  # noqa: E731
    feet_z = lambda q: torch.minimum(_z(q, "right_foot"), _z(q, "left_foot"))  # noqa: E731
    moving = lambda q: torch.maximum(_gt(o(q).speed, 0.4, 0.1), _gt(o(q).spin, 1.0, 0.25))  # noqa: E731
    turned = lambda q: _gt(o(q).turned, 35 * DEG, 6 * DEG)  # noqa: E731
    near = lambda q: _lt(o(q).pelvis_dist, 0.6, 0.1)  # noqa: E731
    facing = lambda q: _lt(torch.atan2(o(q).pos[:, 1].abs(), o(q).pos[:, 0]), 30 * DEG, 6 * DEG)  # noqa: E731
    return [
        Phrase((f"touching the {n} with a hand", f"holding the {n}", f"a hand on the {n}"), 1.2,
               lambda q: _lt(o(q).hand_dist, 0.08, 0.03)),
        Phrase((f"kicking the {n}", f"a foot touching the {n}"), 1.2, lambda q: _lt(o(q).foot_dist, 0.08, 0.03)),
        Phrase((f"sitting on the {n}", f"seated on the {n}"), 1.5,
               lambda q: _lt(o(q).seat_dist, 0.04, 0.02) * _gt(q.pelvis_z, 0.3, 0.04) * _torso_up(q)),
        Phrase((f"standing on the {n}", f"climbing onto the {n}"), 1.2,
               lambda q: _lt(o(q).stand_dist, 0.04, 0.02) * _gt(feet_z(q), 0.3, 0.05)),
        Phrase((f"leaning against the {n}", f"resting the body on the {n}"), 1.0,
               lambda q: _lt(o(q).torso_dist, 0.1, 0.03) * _gt(q.pelvis_z, 0.5, 0.05)),
        Phrase((f"the {n} moving", f"pushing the {n}", f"the {n} rolling"), 1.2, moving),
        Phrase((f"the {n} sent far from where it was", f"the {n} pushed far away"), 1.0,
               lambda q: _gt(o(q).displacement, 1.0, 0.2)),
        Phrase((f"lifting the {n} up", f"the {n} held up in the air"), 1.2, lambda q: _gt(o(q).lift, 0.3, 0.06)),
        Phrase((f"opening the {n}", f"the {n} swung open"), 1.2, turned),
        Phrase((f"knocking the {n} over", f"the {n} tipped over"), 1.2, turned),
        Phrase((f"standing next to the {n}", f"close to the {n}", f"beside the {n}"), 0.8,
               lambda q: near(q) * _gt(q.pelvis_z, 0.6, 0.04)),
        Phrase((f"far away from the {n}",), 0.6, lambda q: _gt(o(q).pelvis_dist, 2.0, 0.2)),
        Phrase((f"facing the {n}", f"looking at the {n}"), 0.6, facing),
        Phrase((f"walking toward the {n}", f"approaching the {n}"), 1.0, lambda q: _gt(o(q).approach, 0.4, 0.1)),
        Phrase((f"walking away from the {n}", f"moving away from the {n}"), 1.0,
               lambda q: _lt(o(q).approach, -0.4, 0.1)),
        Phrase((f"walking around the {n}", f"circling the {n}"), 1.0,
               lambda q: _gt(o(q).orbit, 0.5, 0.1) * _lt(o(q).pelvis_dist, 1.5, 0.2)),
    ]


class PoseCaptioner:
    """Fixed vocabulary of :class:`Phrase` posecodes; ``activations`` maps states to (N, P) in [0, 1].

    ``phrases``: canonical texts (P,) in activation-column order; ``phrase_texts``: all texts of
    each; ``weights``: (P,) float32, each phrase's weight in the agent feature (specific postures
    weigh more than generic ones such as "standing up straight"); ``directions``: (P,) direction
    tags or None; ``verticals``: (P,) "up" / "down" tags or None. ``body_names``: the body order of ``body_pos`` (default the asset's).
    ``scene_object`` (an :class:`~anyskill.scene.SceneObject`): adds :func:`object_phrases` for its
    noun, computed from the object's current state in the simulator (so ``activations`` must be
    given that simulator's worlds, in order).
    """

    def __init__(self, phrases: Sequence[Phrase] | None = None, body_names: Sequence[str] = BODY_NAMES,
                 scene_object=None):  # fmt: skip
        self._phrases = list(phrases) if phrases is not None else _default_phrases()
        self.scene_object = scene_object
        self.noun = scene_object.scene.noun if scene_object is not None else None
        num_pose = len(self._phrases)
        if scene_object is not None:
            self._phrases += object_phrases(self.noun)
        self.object_mask = torch.arange(len(self._phrases)) >= num_pose  # (P,) the object phrases
        self.body_names = tuple(body_names)
        missing = set(BODY_NAMES) - set(self.body_names)
        if missing:
            raise ValueError(f"body_names lacks {sorted(missing)}")
        self._perm = [self.body_names.index(n) for n in BODY_NAMES]
        self._identity = self._perm == list(range(len(BODY_NAMES)))
        self.phrases: list[str] = [p.texts[0] for p in self._phrases]
        self.phrase_texts: list[tuple[str, ...]] = [tuple(p.texts) for p in self._phrases]
        self.weights = torch.tensor([p.weight for p in self._phrases], dtype=torch.float32)
        self.directions: list[str | None] = [p.direction for p in self._phrases]
        self.verticals: list[str | None] = [p.vertical for p in self._phrases]

    @property
    def num_phrases(self) -> int:
        return len(self._phrases)

    def quantities(self, body_pos: Tensor, root_lin_vel: Tensor | None = None,
                   root_ang_vel: Tensor | None = None) -> PoseQuantities:  # fmt: skip
        canonical = body_pos if self._identity else body_pos[:, self._perm]  # a list index would sync with a GPU
        return pose_quantities(canonical, root_lin_vel, root_ang_vel, scene_object=self.scene_object)

    def activations(self, body_pos: Tensor, body_rot: Tensor | None = None, root_lin_vel: Tensor | None = None,
                    root_ang_vel: Tensor | None = None) -> Tensor:  # fmt: skip
        """(N, P) phrase activations in [0, 1].

        ``body_pos`` (N, 15, 3) [m] world, z up, floor at 0 (heights are taken from :data:`HEIGHT_ZERO`); ``body_rot`` is accepted for interface
        symmetry and unused (the heading comes from the hips); ``root_lin_vel`` [m/s] and
        ``root_ang_vel`` [rad/s] (N, 3) world, optional (locomotion phrases stay 0 without them).
        """
        q = self.quantities(body_pos, root_lin_vel, root_ang_vel)
        return torch.stack([p.rule(q) for p in self._phrases], dim=1)

    def caption(self, body_pos: Tensor, body_rot: Tensor | None = None, root_lin_vel: Tensor | None = None,
                root_ang_vel: Tensor | None = None, threshold: float = 0.5) -> list[list[str]]:  # fmt: skip
        """Per world, the phrases with activation > ``threshold`` (for reading, not the hot path)."""
        act = self.activations(body_pos, body_rot, root_lin_vel, root_ang_vel) > threshold
        return [[self.phrases[j] for j in row.nonzero().flatten().tolist()] for row in act]
