"""Reference motion clips, converted once to the simulator's coordinates and sampled in batches.

A clip on disk (``motions/*.npz``, listed in ``motions/index.json``) holds local joint rotations
(body 0: the pelvis's world rotation), the pelvis origin's world position and smoothed world
velocities. At load each clip becomes the simulator's generalised coordinates: root position and
rotation plus the 28 hinge angles of ``HumanoidSpec.dof_names``.

* 3-DOF bodies (x, y, z hinges): exact intrinsic-XYZ Euler decomposition of the local rotation.
  Each rotation has two angle triples; a Viterbi pass over the clip picks, per frame, the one of
  least joint-limit violation, with ``branch_switch_cost`` [per rad of jump] against switching
  between frames (0 = purely per-frame choice; on the 93 clips the default 0.3 cuts the >1 rad
  frame-to-frame jumps from 422 to 239 for 2% more frames beyond a limit).
* 1-DOF bodies (elbows, knees): the twist angle about the hinge axis (swing is dropped; the
  data's elbows and knees have none).
* Angles are stored as the 2 pi representative nearest the middle of each joint range: plain
  unwrapping over time drifts by whole turns where an arm circles near gimbal lock (Euler
  angles wind there), leaving angles hundreds of degrees outside the limits.
* ``dof_vel``: central differences (one-sided at the ends) times fps, taken between each frame
  and its neighbours re-expressed as the equivalent angles nearest it (unwrapped locally, so 2 pi
  wraps and branch switches never show up as velocity spikes).
* Root velocities: the data's ``global_velocity[:, 0]`` / ``global_angular_velocity[:, 0]``
  (world frame, pelvis origin; the data smoothed them with a Gaussian of sigma = 2 frames), or with
  ``root_velocity="differences"`` central differences of the root's positions and rotations, taken the
  way ``dof_vel`` is (the simulator's velocities are instantaneous, not smoothed), or with
  ``root_velocity="step"`` backward differences (frame t against frame t-1), which is how a
  ``HumanoidEnv`` built on such a library measures the simulator's root velocity too: the root's
  displacement over the last control step. The simulator's instantaneous root velocity carries the
  contact impulses of the last substep: under the shipped LLC its power at 9-15 Hz is 15-42 times the
  smoothed data's (mean actions; 85-583 times with the training noise), a texture the clips lack
  (``scripts/llc_feature_spectrum.py``; taking it away did not slow a fresh discriminator on the CPU: README).

Units: metres, radians, seconds. Body order: ``skeleton.json``'s ``node_names`` = MJCF order.
"""

from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

from . import rotations as rot
from .asset import HumanoidSpec, load_humanoid_spec
from .paths import DataNotFoundError, data_root

__all__ = ["MotionDataError", "MotionState", "Skeleton", "ClipEntry", "DofMap", "MotionLib", "forward_kinematics",
           "load_skeleton", "load_index", "load_clip_arrays", "load_categories", "CATEGORIES_PATH", "LOCOMOTION",
           "ACTIONS", "ROOT_VELOCITIES", "root_velocity_differences"]  # fmt: skip

CATEGORIES_PATH = Path(__file__).resolve().parent / "data" / "motion_categories.json"
LOCOMOTION = ("move_around", "act_in_place", "combined")
ACTIONS = ("attack", "crawl", "jump", "dance", "usual")
ROOT_VELOCITIES = ("data", "differences", "step")  # MotionLib's root_velocity: the data's smoothed ones, central or backward differences
QUAT_NORM_TOL = 1e-3
"""Largest accepted | |q| - 1 | of a stored rotation (the data are rounded to 5 decimals)."""
FIELDS = ("local_rotation_xyzw", "root_translation", "global_velocity", "global_angular_velocity", "local_translation",
          "fps")  # fmt: skip


class MotionDataError(ValueError):
    """A motion file is malformed or does not fit the humanoid; the message names the file and field."""


@dataclass
class MotionState:
    """Reference state of N samples (torch, float32, on the library's device). Units m, rad, s."""

    root_pos: Tensor  # (N, 3) pelvis origin, world
    root_rot: Tensor  # (N, 4) pelvis rotation xyzw, world
    root_lin_vel: Tensor  # (N, 3) pelvis origin velocity, world [m/s]
    root_ang_vel: Tensor  # (N, 3) pelvis angular velocity, world [rad/s]
    dof_pos: Tensor  # (N, 28) hinge angles, spec.dof_names order
    dof_vel: Tensor  # (N, 28) [rad/s]
    body_pos: Tensor | None  # (N, 15, 3) body origins, world (None from state_at(..., with_bodies=False))
    body_rot: Tensor | None  # (N, 15, 4) body rotations, world
    local_rot: Tensor | None  # (N, 15, 4) rotation in the parent frame (body 0: root_rot)


@dataclass(frozen=True)
class Skeleton:
    """``skeleton.json``: body names, parents (-1 for the root) and offsets in the parent frame (B, 3) [m]."""

    node_names: tuple[str, ...]
    parent_indices: tuple[int, ...]
    local_translation: np.ndarray


@dataclass(frozen=True)
class ClipEntry:
    """One row of ``index.json``."""

    file: str
    frames: int
    fps: float
    loop: bool


def _read_json(path: Path) -> object:
    if not path.is_file():
        raise MotionDataError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MotionDataError(f"{path}: not valid JSON ({exc})") from None


def load_skeleton(path: Path, spec: HumanoidSpec) -> Skeleton:
    """Read ``skeleton.json`` and check it is the asset's tree (names, parents, offsets)."""
    raw = _read_json(path)
    if not isinstance(raw, dict):
        raise MotionDataError(f"{path}: expected an object with node_names, parent_indices, local_translation")
    for key in ("node_names", "parent_indices", "local_translation"):
        if key not in raw:
            raise MotionDataError(f"{path}: missing field {key!r}")
    names, parents = raw["node_names"], raw["parent_indices"]
    if list(names) != spec.body_names:
        raise MotionDataError(f"{path}: field 'node_names' {names} differs from the asset's body names {spec.body_names}")
    if list(parents) != spec.parent_indices:
        raise MotionDataError(f"{path}: field 'parent_indices' {parents} differs from the asset's {spec.parent_indices}")
    offsets = np.asarray(raw["local_translation"], dtype=np.float64)
    expected = np.array([b.pos for b in spec.bodies], dtype=np.float64)
    if offsets.shape != expected.shape or not np.allclose(offsets, expected, atol=1e-5):
        raise MotionDataError(f"{path}: field 'local_translation' differs from the body offsets of {spec.source}")
    return Skeleton(tuple(names), tuple(parents), offsets)


def load_index(path: Path) -> list[ClipEntry]:
    """Read ``index.json``: a list of {file, frames, fps, seconds, tag: 'loop'|'pass'}."""
    raw = _read_json(path)
    if not isinstance(raw, list):
        raise MotionDataError(f"{path}: expected a list of clip entries")
    entries, seen = [], set()
    for i, e in enumerate(raw):
        where = f"{path}: entry {i}"
        if not isinstance(e, dict) or not {"file", "frames", "fps", "tag"} <= set(e):
            raise MotionDataError(f"{where}: needs fields 'file', 'frames', 'fps', 'tag'")
        name = e["file"]
        if not isinstance(name, str) or not name.endswith(".npz") or "/" in name or "\\" in name:
            raise MotionDataError(f"{where}: field 'file' must be a plain *.npz name, got {name!r}")
        if name in seen:
            raise MotionDataError(f"{where}: field 'file' {name!r} is listed twice")
        if not isinstance(e["frames"], int) or e["frames"] < 2:
            raise MotionDataError(f"{where} ({name}): field 'frames' must be an integer >= 2, got {e['frames']!r}")
        if not isinstance(e["fps"], (int, float)) or not e["fps"] > 0:
            raise MotionDataError(f"{where} ({name}): field 'fps' must be positive, got {e['fps']!r}")
        if e["tag"] not in ("loop", "pass"):
            raise MotionDataError(f"{where} ({name}): field 'tag' must be 'loop' or 'pass', got {e['tag']!r}")
        seen.add(name)
        entries.append(ClipEntry(name, e["frames"], float(e["fps"]), e["tag"] == "loop"))
    return entries


def load_clip_arrays(path: Path, entry: ClipEntry, skeleton: Skeleton) -> dict[str, np.ndarray]:
    """Read one clip npz (no pickles), validate it against its index entry and the skeleton; float64 arrays."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise MotionDataError(f"{path}: listed in index.json but the file does not exist") from None
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise MotionDataError(f"{path}: not a readable npz of plain arrays ({exc})") from None
    missing, extra = set(FIELDS) - set(arrays), set(arrays) - set(FIELDS)
    if missing:
        raise MotionDataError(f"{path}: missing field(s) {sorted(missing)}")
    if extra:
        raise MotionDataError(f"{path}: unexpected field(s) {sorted(extra)}")
    t, nb = entry.frames, len(skeleton.node_names)
    shapes = dict(local_rotation_xyzw=(t, nb, 4), root_translation=(t, 3), global_velocity=(t, nb, 3),
                  global_angular_velocity=(t, nb, 3), local_translation=(nb, 3), fps=())  # fmt: skip
    out = {}
    for key, shape in shapes.items():
        a = arrays[key]
        if a.dtype not in (np.float32, np.float64):
            raise MotionDataError(f"{path}: field {key!r} has dtype {a.dtype}, expected float32")
        if a.shape != shape:
            why = f"{t} frames from index.json, {nb} bodies from skeleton.json"
            raise MotionDataError(f"{path}: field {key!r} has shape {a.shape}, expected {shape} ({why})")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise MotionDataError(f"{path}: field {key!r} has NaN/inf values (first at index {tuple(bad)})")
        out[key] = a.astype(np.float64)
    fps = float(out["fps"])
    if abs(fps - entry.fps) > 1e-4 * entry.fps:
        raise MotionDataError(f"{path}: field 'fps' is {fps}, but index.json says {entry.fps}")
    dev = np.abs(np.linalg.norm(out["local_rotation_xyzw"], axis=-1) - 1.0)
    if dev.max() > QUAT_NORM_TOL:
        f, b = np.unravel_index(dev.argmax(), dev.shape)
        where = f"|norm - 1| = {dev.max():.3g} at frame {f}, body {skeleton.node_names[b]}; tolerance {QUAT_NORM_TOL}"
        raise MotionDataError(f"{path}: field 'local_rotation_xyzw' is not unit quaternions ({where})")
    if not np.allclose(out["local_translation"], skeleton.local_translation, atol=1e-5):
        raise MotionDataError(f"{path}: field 'local_translation' differs from skeleton.json")
    return out


def load_categories(path: Path = CATEGORIES_PATH) -> dict[str, tuple[str, str]]:
    """``motion_categories.json`` as {clip file: (locomotion, action)}, values checked."""
    raw = _read_json(path)
    clips = raw.get("clips") if isinstance(raw, dict) else None
    if not isinstance(clips, dict):
        raise MotionDataError(f"{path}: missing field 'clips' (an object of clip file -> category)")
    out = {}
    for name, c in clips.items():
        loc, act = (c.get("locomotion"), c.get("action")) if isinstance(c, dict) else (None, None)
        if loc not in LOCOMOTION or act not in ACTIONS:
            raise MotionDataError(f"{path}: clip {name!r} needs 'locomotion' in {LOCOMOTION} and 'action' in {ACTIONS}")
        out[name] = (loc, act)
    return out


def root_velocity_differences(root_pos: Tensor, root_rot: Tensor, fps: float, backward: bool = False) -> tuple[Tensor, Tensor]:
    """World-frame linear and angular root velocities (T, 3) of one clip from its positions (T, 3) and unit
    rotations xyzw (T, 4): central differences (one-sided at the ends) times fps, as ``dof_vel``; the angular
    one is the rotation vector of q[t+1] q[t-1]^-1 over two frames' time. ``backward``: frame t against
    frame t-1 (frame 0 against frame 1), the root's motion over the step that ended at frame t."""
    if root_pos.shape[0] < 2:
        return torch.zeros_like(root_pos), torch.zeros_like(root_pos)
    t = torch.arange(root_pos.shape[0])
    if backward:
        nxt, prv = t.clamp(min=1), (t - 1).clamp(min=0)
    else:
        nxt, prv = (t + 1).clamp(max=len(t) - 1), (t - 1).clamp(min=0)
    span = ((nxt - prv).to(root_pos.dtype) / fps).unsqueeze(-1)  # [s]: two frames, one at the ends
    turn = rot.quat_normalize(rot.quat_mul(root_rot[nxt], rot.quat_conjugate(root_rot[prv])))
    return (root_pos[nxt] - root_pos[prv]) / span, rot.quat_to_exp_map(turn) / span


def forward_kinematics(root_pos: Tensor, root_rot: Tensor, local_rot: Tensor, local_translation: Tensor,
                       parent_indices: Sequence[int]) -> tuple[Tensor, Tensor]:  # fmt: skip
    """World body poses from local rotations: (..., 3), (..., 4), (..., B, 4), (B, 3) -> (..., B, 3), (..., B, 4).

    ``local_rot[..., 0]`` is ignored (the root's rotation is ``root_rot``); parents precede children.
    """
    pos, quat = [root_pos], [root_rot]
    for i in range(1, len(parent_indices)):
        p = parent_indices[i]
        pos.append(pos[p] + rot.quat_rotate(quat[p], local_translation[i]))
        quat.append(rot.quat_mul(quat[p], local_rot[..., i, :]))
    return torch.stack(pos, dim=-2), torch.stack(quat, dim=-2)


class DofMap:
    """Maps local body rotations (..., B, 4) to and from the hinge angles (..., D) of a ``HumanoidSpec``.

    Bodies with three hinges must have axes x, y, z in that order (intrinsic XYZ Euler chain);
    one-hinge bodies may have any axis; hinge-less bodies (hands) are rigid.
    """

    def __init__(self, spec: HumanoidSpec, device: str | torch.device = "cpu"):
        ball_b, ball_c, hinge_b, hinge_c, axes, col = [], [], [], [], [], 0
        for b, body in enumerate(spec.bodies):
            n = len(body.dofs)
            if n == 3 and [d.axis for d in body.dofs] == [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)] and b:
                ball_b.append(b)
                ball_c.append([col, col + 1, col + 2])
            elif n == 1 and b:
                hinge_b.append(b)
                hinge_c.append(col)
                axes.append(body.dofs[0].axis)
            elif n:
                raise ValueError(f"{spec.source}: body {body.name}: need 0, 1 or 3 (x, y, z) hinges, none on the root")
            col += n
        long = dict(dtype=torch.long, device=device)
        self.ball_bodies = torch.tensor(ball_b, **long)  # (n3,)
        self.ball_cols = torch.tensor(ball_c, **long).reshape(-1, 3)  # (n3, 3) columns of the x, y, z hinges
        self.hinge_bodies = torch.tensor(hinge_b, **long)  # (n1,)
        self.hinge_cols = torch.tensor(hinge_c, **long)  # (n1,)
        ax = torch.tensor(axes, dtype=torch.float64, device=device).reshape(-1, 3)
        self.hinge_axes = ax / ax.norm(dim=-1, keepdim=True)  # (n1, 3)
        limits = torch.as_tensor(spec.dof_limits(), dtype=torch.float64, device=device)
        self.lower, self.upper = limits[:, 0], limits[:, 1]  # (D,) [rad]
        self.num_bodies, self.num_dofs = len(spec.bodies), col

    def to_local_rot(self, dof_pos: Tensor, root_rot: Tensor | None = None) -> Tensor:
        """(..., D) -> (..., B, 4); body 0 is ``root_rot`` (..., 4) or identity, hinge-less bodies identity."""
        out = rot.quat_identity((*dof_pos.shape[:-1], self.num_bodies), dtype=dof_pos.dtype, device=dof_pos.device)
        out[..., self.ball_bodies, :] = rot.euler_xyz_to_quat(dof_pos[..., self.ball_cols])
        angle = dof_pos[..., self.hinge_cols]
        out[..., self.hinge_bodies, :] = rot.quat_from_axis_angle(self.hinge_axes.to(dof_pos), angle)
        if root_rot is not None:
            out[..., 0, :] = root_rot
        return out

    def candidates(self, local_rot: Tensor) -> Tensor:
        """Both XYZ triples of each 3-hinge body (principal first), the twist of each 1-hinge body.

        (..., B, 4) -> (..., 2, D).
        """
        e0 = rot.quat_to_euler_xyz(local_rot[..., self.ball_bodies, :])  # (..., n3, 3)
        twist = rot.quat_twist_angle(local_rot[..., self.hinge_bodies, :], self.hinge_axes.to(local_rot))
        cand = local_rot.new_zeros(*local_rot.shape[:-2], 2, self.num_dofs)
        cand[..., 0, self.ball_cols] = e0
        cand[..., 1, self.ball_cols] = rot.euler_xyz_other_branch(e0)
        cand[..., self.hinge_cols] = twist.unsqueeze(-2)
        return cand

    def wrap_to_range(self, dof: Tensor) -> Tensor:
        """The 2 pi representative of each angle in [c - pi, c + pi), c the middle of its joint range."""
        c = (0.5 * (self.lower + self.upper)).to(dof)
        return rot.wrap_to_pi(dof - c) + c

    def nearest(self, cand: Tensor, ref: Tensor) -> Tensor:
        """The equivalent of ``cand`` (..., 2, D) closest to ``ref`` (..., D): the branch of least wrapped L1
        distance, each angle shifted by 2 pi to within pi of ``ref``."""
        d = rot.wrap_to_pi(cand - ref.unsqueeze(-2))
        dist = d[..., self.ball_cols].abs().sum(-1)  # (..., 2, n3)
        branch = torch.zeros(ref.shape, dtype=torch.long, device=ref.device)
        branch[..., self.ball_cols] = dist.argmin(-2).unsqueeze(-1)
        return ref + d.gather(-2, branch.unsqueeze(-2)).squeeze(-2)

    def from_local_rot(self, local_rot: Tensor, switch_cost: float = 0.3) -> Tensor:
        """Hinge angles of one trajectory (T, B, 4) -> (T, D): branches by :func:`rotations.euler_xyz_branch_path`,
        each angle the 2 pi representative nearest its joint range."""
        dof = self.candidates(local_rot)[:, 0]
        lo, hi = self.lower[self.ball_cols].to(dof), self.upper[self.ball_cols].to(dof)
        dof[:, self.ball_cols] = rot.euler_xyz_branch_path(dof[:, self.ball_cols], lo, hi, switch_cost)
        return self.wrap_to_range(dof)

    def trajectory(self, local_rot: Tensor, fps: float, switch_cost: float = 0.3) -> tuple[Tensor, Tensor, Tensor]:
        """One clip (T, B, 4) -> dof_pos, dof_next, dof_vel, each (T, D).

        ``dof_next[t]`` is frame t+1's rotation as the angles nearest ``dof_pos[t]`` (interpolating
        towards it never crosses a 2 pi wrap or branch switch). ``dof_vel`` [rad/s]: central
        differences (one-sided at the ends) of the neighbours re-expressed nearest frame t.
        """
        cand = self.candidates(local_rot)
        dof = self.from_local_rot(local_rot, switch_cost)
        nxt = self.nearest(cand[1:], dof[:-1])  # frame t+1 near frame t
        prev = self.nearest(cand[:-1], dof[1:])  # frame t near frame t+1
        vel = torch.empty_like(dof)
        vel[1:-1] = 0.5 * fps * (nxt[1:] - prev[:-1])
        vel[0] = fps * (nxt[0] - dof[0])
        vel[-1] = fps * (dof[-1] - prev[-1])
        return dof, torch.cat((nxt, dof[-1:])), vel


class MotionLib:
    """All clips of a motion folder as flat per-frame tensors, with vectorised sampling and interpolation.

    ``data_dir`` is the folder holding ``index.json``, ``skeleton.json`` and the clips (default
    ``data_root() / "motions"``); ``clips`` restricts loading to those file names. ``weighting``
    sets ``weights`` (the clip sampling distribution): ``"category"`` (inverse frequency of the
    (locomotion, action) category of ``anyskill/data/motion_categories.json``), ``"uniform"`` or
    ``"duration"``. A clip lasts ``(frames - 1) / fps`` seconds (first to last frame).
    ``branch_switch_cost``: see :func:`rotations.euler_xyz_branch_path` (0 = per-frame choice).

    ``ground_clearance`` [m] (default: ``spec.foot_clearance()``, 5 cm) lifts a clip whose lowest body
    origin is nearer the floor than that, so that a flat foot's sole, not its ankle, rests on the floor
    (``ground_lift`` (C,) says by how much). AMP's retargeting grounds the lowest joint and then adds a
    root offset of 5 cm for this humanoid; the shipped clips lack that step (the lowest origin of every
    clip is at 1 mm), which left the feet 5 cm inside the floor: every reference start popped up at
    ~0.7 m/s, and the motion data stood 5 cm lower than a simulated humanoid can, a difference the
    discriminator could read. 0 keeps the data's heights, as LLCs exported before the lift were trained on
    (``FrozenLLC.ground_clearance``: an LLC is evaluated and driven on the data it learned).
    ``root_velocity``: ``"data"`` (the clips' smoothed velocities), ``"differences"`` or ``"step"`` (module
    docstring; ``"step"`` also sets how a ``HumanoidEnv`` on this library measures the simulator's);
    recorded with the lift (``motion_options``).
    """

    def __init__(
        self,
        data_dir: str | Path | None = None,
        spec: HumanoidSpec | None = None,
        device: str | torch.device = "cpu",
        clips: Sequence[str] | None = None,
        weighting: str = "category",
        categories_path: str | Path = CATEGORIES_PATH,
        branch_switch_cost: float = 0.3,
        ground_clearance: float | None = None,
        root_velocity: str = "data",
    ):
        folder = Path(data_dir) if data_dir is not None else data_root() / "motions"
        if not folder.is_dir():
            hint = "set ANYSKILL_DATA to the data folder holding motions/"
            raise DataNotFoundError(f"motion folder {folder} does not exist: {hint}")
        if root_velocity not in ROOT_VELOCITIES:
            raise ValueError(f"root_velocity must be one of {ROOT_VELOCITIES}, got {root_velocity!r}")
        if weighting not in ("category", "uniform", "duration"):
            raise ValueError(f"weighting must be 'category', 'uniform' or 'duration', got {weighting!r}")
        self.spec = spec if spec is not None else load_humanoid_spec()
        self.device = torch.device(device)
        skeleton = load_skeleton(folder / "skeleton.json", self.spec)
        entries = load_index(folder / "index.json")
        if clips is not None:
            by_name = {e.file: e for e in entries}
            unknown = [c for c in clips if c not in by_name]
            if unknown:
                raise MotionDataError(f"{folder / 'index.json'}: no clip(s) {unknown}")
            entries = [by_name[c] for c in clips]
        if not entries:
            raise MotionDataError(f"{folder / 'index.json'}: no clips to load")
        self.body_names: list[str] = list(skeleton.node_names)
        self.dof_names: list[str] = self.spec.dof_names
        self.parent_indices: list[int] = list(skeleton.parent_indices)
        self.clip_names: list[str] = [e.file for e in entries]
        self.num_clips = len(entries)
        self.branch_switch_cost = float(branch_switch_cost)
        self.dof_map = DofMap(self.spec, self.device)
        f32 = dict(dtype=torch.float32, device=self.device)
        self.local_translation = torch.as_tensor(skeleton.local_translation, **f32)  # (B, 3) [m]
        self.dof_limits = torch.as_tensor(self.spec.dof_limits(), **f32)  # (D, 2) [rad]

        clearance = self.spec.foot_clearance() if ground_clearance is None else float(ground_clearance)
        self.ground_clearance = clearance  # what an LLC trained on this library records (export-llc)
        self.root_velocity = root_velocity  # recorded the same way
        load_map, offsets = DofMap(self.spec), torch.as_tensor(skeleton.local_translation)
        frames: dict[str, list[Tensor]] = {k: [] for k in (*MotionState.__dataclass_fields__, "dof_next")}
        lifts = []
        for e in entries:
            a = {k: torch.as_tensor(v) for k, v in load_clip_arrays(folder / e.file, e, skeleton).items()}
            local = rot.quat_normalize(a["local_rotation_xyzw"])
            root_pos, root_rot = a["root_translation"], local[:, 0]
            dof, dof_next, dof_vel = load_map.trajectory(local, float(a["fps"]), self.branch_switch_cost)
            body_pos, body_rot = forward_kinematics(root_pos, root_rot, local, offsets, self.parent_indices)
            lift = max(0.0, clearance - float(body_pos[..., 2].min()))
            up = torch.tensor([0.0, 0.0, lift], dtype=root_pos.dtype)
            root_pos, body_pos = root_pos + up, body_pos + up.to(body_pos.dtype)
            lifts.append(lift)
            if root_velocity == "data":
                lin_vel, ang_vel = a["global_velocity"][:, 0], a["global_angular_velocity"][:, 0]
            else:
                lin_vel, ang_vel = root_velocity_differences(root_pos, root_rot, float(a["fps"]), backward=root_velocity == "step")
            clip = dict(root_pos=root_pos, root_rot=root_rot, root_lin_vel=lin_vel,
                        root_ang_vel=ang_vel, dof_pos=dof, dof_vel=dof_vel,
                        body_pos=body_pos, body_rot=body_rot, local_rot=local, dof_next=dof_next)  # fmt: skip
            for k, v in clip.items():
                frames[k].append(v)
        self._frames = {k: torch.cat(v).to(**f32) for k, v in frames.items()}
        self.ground_lift = torch.tensor(lifts, **f32)  # (C,) [m] added to each clip's heights
        self.num_frames = torch.tensor([e.frames for e in entries], dtype=torch.long, device=self.device)
        self.fps = torch.tensor([e.fps for e in entries], **f32)
        self.durations = (self.num_frames - 1).to(torch.float32) / self.fps
        self.loops = torch.tensor([e.loop for e in entries], dtype=torch.bool, device=self.device)
        self._start = torch.cumsum(self.num_frames, 0) - self.num_frames
        ends = self._frames["root_pos"][self._start + self.num_frames - 1] - self._frames["root_pos"][self._start]
        self._loop_shift = ends * torch.tensor([1.0, 1.0, 0.0], **f32)  # (C, 3) horizontal root travel per cycle

        categories_path = Path(categories_path)
        known = load_categories(categories_path) if weighting == "category" or categories_path.is_file() else {}
        self.categories: list[tuple[str, str] | None] = [known.get(n) for n in self.clip_names]
        self.weights = self._make_weights(weighting, categories_path)  # (C,), sums to 1

    @property
    def motion_options(self) -> dict:
        """What an LLC trained on this library records about its clips, to rebuild the same library:
        ``MotionLib(**options)``."""
        return {"ground_clearance": self.ground_clearance, "root_velocity": self.root_velocity}

    def _make_weights(self, weighting: str, categories_path: Path) -> Tensor:
        if weighting == "uniform":
            w = torch.ones(self.num_clips, device=self.device)
        elif weighting == "duration":
            w = self.durations.clone()
        else:
            missing = [n for n, c in zip(self.clip_names, self.categories) if c is None]
            if missing:
                raise MotionDataError(f"{categories_path}: no category for clip(s) {missing}; use weighting='uniform'")
            w = torch.tensor([1.0 / self.categories.count(c) for c in self.categories], device=self.device)
        return w / w.sum()

    def forward_kinematics(self, root_pos: Tensor, root_rot: Tensor, local_rot: Tensor) -> tuple[Tensor, Tensor]:
        """(..., 3), (..., 4), (..., 15, 4) -> body_pos (..., 15, 3), body_rot (..., 15, 4); see :func:`forward_kinematics`."""
        return forward_kinematics(root_pos, root_rot, local_rot, self.local_translation.to(root_pos), self.parent_indices)

    def dof_to_local_rot(self, dof_pos: Tensor, root_rot: Tensor | None = None) -> Tensor:
        """Local rotations (..., 15, 4) from hinge angles (..., 28); body 0 is ``root_rot`` or identity, hands identity."""
        return self.dof_map.to_local_rot(dof_pos, root_rot)

    def local_rot_to_dof(self, local_rot: Tensor) -> Tensor:
        """The load-time decomposition of one trajectory: local rotations (T, 15, 4) -> hinge angles (T, 28)."""
        local = rot.quat_normalize(local_rot.detach().cpu().to(torch.float64))
        return DofMap(self.spec).from_local_rot(local, self.branch_switch_cost).to(local_rot)

    def sample_clips(self, n: int, generator: torch.Generator | None = None) -> Tensor:
        """``n`` clip ids (long, on the device) drawn with replacement from ``weights``."""
        return torch.multinomial(self.weights, n, replacement=True, generator=generator)

    def sample_times(self, clip_ids: Tensor, truncate: float = 0.0, generator: torch.Generator | None = None) -> Tensor:
        """Times [s] uniform in [0, max(duration - truncate, 0)] of each clip; (N,) -> (N,)."""
        span = (self.durations[clip_ids] - truncate).clamp_min(0.0)
        return torch.rand(clip_ids.shape, generator=generator, device=self.device) * span

    def state_at(self, clip_ids: Tensor, times: Tensor, with_bodies: bool = True) -> MotionState:
        """Reference states at ``times`` [s] (N,) of clips ``clip_ids`` (N,), blended between the two nearest frames.

        Loop clips wrap time, adding the clip's horizontal root travel per completed cycle; other
        clips clamp to [0, duration]. Root position and all velocities are lerped, root rotation
        slerped; ``dof_pos`` is lerped from frame f's angles towards frame f+1's rotation expressed
        as the angles nearest them (locally unwrapped), then put back in its joint-range window.
        ``local_rot`` is rebuilt from ``dof_pos`` and the bodies by forward kinematics, so the
        state is one the simulator represents exactly (at a frame: the frame, to float32).
        ``with_bodies=False`` leaves ``local_rot``, ``body_pos`` and ``body_rot`` None (cheaper).
        """
        clip_ids = clip_ids.to(self.device, torch.long)
        times = times.to(self.device, torch.float32)
        dur, n = self.durations[clip_ids], self.num_frames[clip_ids]
        loop = self.loops[clip_ids] & (dur > 0)
        cycles = torch.where(loop, torch.floor(times / dur.clamp_min(1e-9)), torch.zeros_like(times))
        x = (times - cycles * dur).clamp(min=0.0).minimum(dur) * self.fps[clip_ids]
        f0 = torch.floor(x).long().minimum(n - 1)
        alpha = (x - f0).clamp(0.0, 1.0)
        g0 = self._start[clip_ids] + f0
        g1 = self._start[clip_ids] + (f0 + 1).minimum(n - 1)
        fr = self._frames

        def lerp(key: str) -> Tensor:
            return torch.lerp(fr[key][g0], fr[key][g1], alpha.reshape(-1, *([1] * (fr[key].dim() - 1))))

        root_pos = lerp("root_pos") + cycles[:, None] * self._loop_shift[clip_ids]
        root_rot = rot.slerp(fr["root_rot"][g0], fr["root_rot"][g1], alpha)
        dof_pos = self.dof_map.wrap_to_range(torch.lerp(fr["dof_pos"][g0], fr["dof_next"][g0], alpha[:, None]))
        if with_bodies:
            local_rot = self.dof_to_local_rot(dof_pos, root_rot)
            body_pos, body_rot = self.forward_kinematics(root_pos, root_rot, local_rot)
        else:  # resets only need the joint state: skip the per-body forward kinematics
            local_rot = body_pos = body_rot = None
        return MotionState(root_pos, root_rot, lerp("root_lin_vel"), lerp("root_ang_vel"), dof_pos, lerp("dof_vel"),
                           body_pos, body_rot, local_rot)  # fmt: skip

    def all_frames(self) -> MotionState:
        """Every frame of every clip, clips back to back (rows ``clip_start[c] : clip_start[c] + num_frames[c]``)."""
        return MotionState(**{k: self._frames[k] for k in MotionState.__dataclass_fields__})

    def frame_table(self) -> dict[str, Tensor]:
        """Flat per-clip and per-frame tensors for sampling on the device (``kernels.resets``).

        Per clip (C,): ``clip_cdf`` (cumulative sampling weights), ``clip_start`` (first row),
        ``clip_num_frames``, ``clip_fps``, ``clip_duration`` [s]. Per frame (F, ...): ``root_pos``,
        ``root_rot``, ``root_lin_vel``, ``root_ang_vel``, ``dof_pos``, ``dof_next`` (the next
        frame as angles nearest this one), ``dof_vel``. Per DOF (D,): ``dof_center`` [rad], the
        middle of the joint range that angles are wrapped around.
        """
        cdf = torch.cumsum(self.weights.double(), 0)
        fr = self._frames
        return {
            "clip_cdf": (cdf / cdf[-1]).float(),
            "clip_start": self._start.int(),
            "clip_num_frames": self.num_frames.int(),
            "clip_fps": self.fps,
            "clip_duration": self.durations,
            **{k: fr[k] for k in ("root_pos", "root_rot", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_next", "dof_vel")},
            "dof_center": (0.5 * (self.dof_map.lower + self.dof_map.upper)).float(),
        }

    def clip_frames(self, clip_id: int) -> MotionState:
        """Every frame of one clip as stored (bodies by FK of the data's local rotations); leading dim T."""
        s = int(self._start[clip_id])
        sl = slice(s, s + int(self.num_frames[clip_id]))
        return MotionState(**{k: self._frames[k][sl] for k in MotionState.__dataclass_fields__})

    def joint_limit_report(self, tol: float = 1e-4) -> list[dict]:
        """Per clip: frames with some angle beyond its limit by more than ``tol`` [rad], the worst excess and DOF."""
        report = []
        for c, name in enumerate(self.clip_names):
            excess = rot.limit_violation(self.clip_frames(c).dof_pos, self.dof_limits[:, 0], self.dof_limits[:, 1])
            report.append(dict(clip=name, frames=excess.shape[0], frames_over=int((excess > tol).any(1).sum()),
                               max_excess_deg=math.degrees(float(excess.max())),
                               worst_dof=self.dof_names[int(excess.max(0).values.argmax())]))  # fmt: skip
        return report
