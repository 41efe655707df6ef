"""Interaction scenes: a USD object beside the humanoid, what the camera and the scorers need of it.

A scene is a USD file whose root layer's ``customLayerData["anyskill"]`` names its ``object``
(the prim name of the rigid body that matters), a ``noun`` for it, and the camera
(``camera_offset``, ``look_at_offset``, optional ``look_at_humanoid``): see :mod:`anyskill.scene_usd`, which writes the four
shipped ones (ball, door, chair, pillar) to ``assets_usd/scenes/``. :func:`load_scene` takes a
shipped name or a path. No task-specific reward: the object only enters the HLC's observation
(:meth:`SceneObject.observations`), the camera (aimed at the object, so CLIP sees it) and the
offline scorer's object phrases (``pose_captioner.object_phrases``), which read the object's
state through :meth:`SceneObject.quantities`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import warp as wp
from torch import Tensor

from .paths import scenes_dir
from .rotations import calc_heading_quat_inv, quat_conjugate, quat_mul, quat_rotate, quat_to_tan_norm

__all__ = ["Scene", "SceneObject", "ObjectQuantities", "load_scene", "scene_named_by", "shipped_scenes"]

_KEYS = ("object", "noun", "camera_offset", "look_at_offset")  # required; ``look_at_humanoid`` defaults to 0


@dataclass(frozen=True)
class Scene:
    """A scene file and what its layer data says: the object's prim name and noun, the camera [m]."""

    name: str
    path: Path
    object: str
    noun: str
    camera_offset: tuple[float, float, float]
    look_at_offset: tuple[float, float, float]
    look_at_humanoid: float = 0.0

    def camera(self):
        """The :class:`~anyskill.render.CameraConfig` of this scene (224 x 224, 45 degrees)."""
        from .render import CameraConfig

        return CameraConfig(target_body=self.object, offset=self.camera_offset, look_at_offset=self.look_at_offset,
                            look_at_humanoid=self.look_at_humanoid)  # fmt: skip

    def to_dict(self) -> dict:
        return {"name": self.name, "path": str(self.path), "object": self.object, "noun": self.noun,
                "camera_offset": list(self.camera_offset), "look_at_offset": list(self.look_at_offset),
                "look_at_humanoid": self.look_at_humanoid}  # fmt: skip


def shipped_scenes() -> list[str]:
    return sorted(p.stem for p in scenes_dir().glob("*.usda"))


def scene_named_by(text: str) -> str | None:
    """The shipped scene whose object the text names ("kick the ball" -> "ball"), else None: a run
    without that scene has no object to act on, which a user should hear before training."""
    import re

    for name in shipped_scenes():
        noun = load_scene(name).noun
        if re.search(rf"\b{re.escape(noun.lower())}s?\b", text.lower()):
            return name
    return None


def load_scene(name_or_path: str | Path) -> Scene:
    """A shipped scene by name (``ball``, ``door``, ``chair``, ``pillar``) or any USD file with the layer data."""
    text = str(name_or_path)
    path = Path(text).expanduser()
    if not path.suffix and not path.exists():
        path = scenes_dir() / f"{text}.usda"
        if not path.is_file():
            raise FileNotFoundError(f"no scene {text!r}: give a USD file or one of {shipped_scenes()}")
    if not path.is_file():
        raise FileNotFoundError(f"scene USD {path} not found")
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    if layer is None:
        raise ValueError(f"{path}: not a USD layer")
    meta = dict(layer.customLayerData.get("anyskill", {}))
    missing = [k for k in _KEYS if k not in meta]
    if missing:
        raise ValueError(f"{path}: customLayerData['anyskill'] lacks {missing} (see anyskill/scene_usd.py)")
    vec = lambda k: tuple(float(v) for v in meta[k])  # noqa: E731
    try:
        cam, look = vec("camera_offset"), vec("look_at_offset")
    except (TypeError, ValueError):
        raise ValueError(f"{path}: camera_offset and look_at_offset must be 3 numbers") from None
    if len(cam) != 3 or len(look) != 3:
        raise ValueError(f"{path}: camera_offset and look_at_offset must be 3 numbers")
    try:
        mix = float(meta.get("look_at_humanoid", 0.0))
    except (TypeError, ValueError):
        raise ValueError(f"{path}: look_at_humanoid must be a number") from None
    return Scene(name=path.stem, path=path.resolve(), object=str(meta["object"]), noun=str(meta["noun"]),
                 camera_offset=cam, look_at_offset=look, look_at_humanoid=mix)  # fmt: skip


@dataclass
class ObjectQuantities:
    """The object's state against the humanoid, for the scorer's object phrases; (N,) unless noted.

    Distances are to the object's collision surface (negative inside) [m]; ``pos`` is the object
    origin in the humanoid's heading frame (see ``pose_captioner``), z absolute."""

    pos: Tensor  # (N, 3)
    hand_dist: Tensor  # nearer hand
    foot_dist: Tensor  # nearer foot
    pelvis_dist: Tensor
    torso_dist: Tensor  # nearer of torso and head
    seat_dist: Tensor  # from the point 0.15 m under the pelvis origin (the hip joints): ~0 when sat on it
    stand_dist: Tensor  # from the points 0.1 m under the ankles (the soles), the nearer
    speed: Tensor  # object origin [m/s]
    spin: Tensor  # angular speed [rad/s]
    displacement: Tensor  # horizontal distance from the authored position [m]
    lift: Tensor  # height over the authored position [m]
    turned: Tensor  # rotation angle from the authored orientation [rad]
    approach: Tensor  # humanoid root velocity towards the object [m/s] (negative: away)
    orbit: Tensor  # humanoid root speed across the line to the object [m/s]


class SceneObject:
    """The scene's object in a :class:`~anyskill.sim.HumanoidSim`: its state (torch views), the distance
    from points to its collision shapes, and the HLC's observation of it."""

    def __init__(self, sim, scene: Scene):
        self.scene, self.sim = scene, sim
        self.body = sim.scene_body(scene.object)
        model = sim.model
        typ, body = model.shape_type.numpy(), model.shape_body.numpy()
        mine = np.flatnonzero(body == self.body)  # world 0's body indices are the per-world ones
        if not len(mine):
            raise ValueError(f"{scene.path}: the object {scene.object!r} has no collision shape")
        tdev = wp.device_to_torch(sim.device)
        xf = torch.as_tensor(model.shape_transform.numpy()[mine], dtype=torch.float32, device=tdev)
        self.shape_type = torch.as_tensor(typ[mine].astype(np.int64), device=tdev)
        self.shape_scale = torch.as_tensor(model.shape_scale.numpy()[mine], dtype=torch.float32, device=tdev)
        self.shape_pos, self.shape_rot = xf[:, :3], xf[:, 3:]
        q0 = torch.as_tensor(model.body_q.numpy()[self.body], dtype=torch.float32, device=tdev)
        self.initial_pos, self.initial_rot = q0[:3], q0[3:]

    def pose(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(pos (N, 3), rot (N, 4) xyzw, linear (N, 3), angular (N, 3) velocity), world frame."""
        q = wp.to_torch(self.sim.views.body_q)[:, self.body]
        qd = wp.to_torch(self.sim.views.body_qd)[:, self.body]
        return q[:, :3], q[:, 3:], qd[:, :3], qd[:, 3:]

    def distance(self, points: Tensor, pos: Tensor | None = None, rot: Tensor | None = None) -> Tensor:
        """Distance (N, K) from world points (N, K, 3) to the object's surface (the nearest of its shapes;
        negative inside): spheres, capsules, cylinders and boxes exactly, other shapes as spheres."""
        if pos is None or rot is None:
            pos, rot = self.pose()[:2]
        n, k = points.shape[:2]
        s = self.shape_pos.shape[0]
        rot_s = quat_mul(rot[:, None].expand(n, s, 4), self.shape_rot[None].expand(n, s, 4))  # (N, S, 4)
        centre = pos[:, None] + quat_rotate(rot[:, None].expand(n, s, 4), self.shape_pos[None].expand(n, s, 3))
        rel = points[:, None] - centre[:, :, None]  # (N, S, K, 3)
        local = quat_rotate(quat_conjugate(rot_s)[:, :, None].expand(n, s, k, 4), rel)
        scale = self.shape_scale[None, :, None]  # (1, S, 1, 3)
        typ = self.shape_type[None, :, None]
        radius = scale[..., 0]
        sphere = local.norm(dim=-1) - radius
        capsule_axis = local[..., 2].clamp(-scale[..., 1], scale[..., 1])
        capsule = torch.stack((local[..., 0], local[..., 1], local[..., 2] - capsule_axis), -1).norm(dim=-1) - radius
        q = local.abs() - scale
        box = q.clamp_min(0).norm(dim=-1) + q.max(dim=-1).values.clamp_max(0)
        radial = local[..., :2].norm(dim=-1) - radius
        along = local[..., 2].abs() - scale[..., 1]
        cyl_q = torch.stack((radial, along), -1)
        cylinder = cyl_q.clamp_min(0).norm(dim=-1) + cyl_q.max(dim=-1).values.clamp_max(0)
        d = torch.where(typ == 7, box, torch.where(typ == 4, capsule, torch.where(typ == 6, cylinder, sphere)))
        return d.min(dim=1).values

    def quantities(self, body_pos: Tensor, root_lin_vel: Tensor | None, heading_pos) -> ObjectQuantities:
        """:class:`ObjectQuantities` from canonical body origins (N, 15, 3) world; ``heading_pos(p)`` maps
        world points (N, 3) into the humanoid's heading frame (the captioner's)."""
        from .rewards.pose_captioner import B

        pos, rot, lin, ang = self.pose()
        if body_pos.shape[0] != pos.shape[0]:
            raise ValueError(f"scene object phrases score the simulator's {pos.shape[0]} worlds, got {body_pos.shape[0]} "
                             "states: score a scene's humanoid only together with its object")
        pos, rot, lin, ang = (t.to(body_pos) for t in (pos, rot, lin, ang))
        pts = body_pos[:, [B["right_hand"], B["left_hand"], B["right_foot"], B["left_foot"], B["pelvis"], B["torso"],
                           B["head"], B["pelvis"], B["right_foot"], B["left_foot"]]]  # fmt: skip
        below = pts.new_zeros(10, 3)
        below[7:, 2] = pts.new_tensor([0.15, 0.1, 0.1])  # under the hips (the seat) and the ankles (the soles)
        pts = pts - below
        d = self.distance(pts, pos, rot)
        q0 = self.initial_rot.to(rot).expand_as(rot)
        dq = quat_mul(rot, quat_conjugate(q0))
        turned = 2.0 * torch.atan2(dq[:, :3].norm(dim=-1), dq[:, 3].abs())
        to_obj = pos[:, :2] - body_pos[:, B["pelvis"], :2]
        toward = torch.nn.functional.normalize(to_obj, dim=-1, eps=1e-6)
        v = root_lin_vel[:, :2] if root_lin_vel is not None else torch.zeros_like(to_obj)
        approach = (v * toward).sum(-1)
        orbit = (v[:, 0] * toward[:, 1] - v[:, 1] * toward[:, 0]).abs()
        return ObjectQuantities(pos=heading_pos(pos), hand_dist=d[:, :2].min(1).values, foot_dist=d[:, 2:4].min(1).values,
                                pelvis_dist=d[:, 4], torso_dist=d[:, 5:7].min(1).values, seat_dist=d[:, 7],
                                stand_dist=d[:, 8:10].min(1).values, speed=lin.norm(dim=-1),
                                spin=ang.norm(dim=-1), displacement=(pos[:, :2] - self.initial_pos[:2].to(pos)).norm(dim=-1),
                                lift=pos[:, 2] - self.initial_pos[2].to(pos), turned=turned, approach=approach, orbit=orbit)  # fmt: skip

    def observations(self, root_pos: Tensor, root_rot: Tensor) -> Tensor:
        """(N, 15) the object as the HLC sees it, in the humanoid's heading frame: position relative to
        the root (3), rotation as tangent + normal (6), linear (3) and angular (3) velocity."""
        pos, rot, lin, ang = self.pose()
        inv = calc_heading_quat_inv(root_rot)
        rel = quat_rotate(inv, pos - root_pos)
        local_rot = quat_to_tan_norm(quat_mul(inv, rot))
        return torch.cat((rel, local_rot, quat_rotate(inv, lin), quat_rotate(inv, ang)), dim=-1)
