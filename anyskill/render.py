"""Batched rendering of the humanoid worlds: a tracking camera per world, one ray-casting launch.

``BatchRenderer`` reads the collision shapes of one world of a :class:`~anyskill.sim.HumanoidSim`
(spheres, capsules, boxes, ellipsoids, cylinders: the humanoid and any shapes that
``SimConfig.scene_paths`` added) into a per-world *template*, because HumanoidSim replicates one
world builder N times. Each render is five launches on the model's device and no host copy:

1. ``kernels.render.compute_camera_poses`` (num_worlds): a look-at camera per world, aimed at a
   body (default the pelvis) from ``CameraConfig.offset`` [m], z up;
2. ``kernels.render.compute_shape_poses`` (num_worlds, shapes): shape poses from ``body_q``;
3. ``kernels.render.compute_screen_bounds`` (num_worlds; with ``ShadingConfig.cull``): the pixel
   rectangle each shape can cover and the ground box its shadow can fall in, then
   ``compute_pixel_masks`` (num_worlds, image side): those rectangles as bits per row and column;
4. ``kernels.render.render_worlds`` (num_worlds, height, width): one thread per pixel; the ground
   plane is not a shape but an analytic checkerboard at z = 0 under a sky gradient.

The result is a torch view of the Warp image, (num_worlds, height, width, 3) float in [0, 1]
(display RGB, row 0 at the top), or uint8. It is overwritten by the next render: clone to keep it.
:meth:`BatchRenderer.render_poses` draws body poses that are not in the simulator (reference
motions). :func:`render_motion` renders a clip frame-batch by frame-batch through the simulator;
``anyskill.bench.bench_render_suite`` (``make bench-render``) measures images/s.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp

from .kernels import render as rk

__all__ = ["CameraConfig", "ShadingConfig", "BatchRenderer", "DEFAULT_PART_COLORS", "render_motion"]

_SKIN = (0.86, 0.67, 0.54)
_SHIRT = (0.22, 0.40, 0.66)
_TROUSERS = (0.20, 0.21, 0.26)
_SHOES = (0.12, 0.10, 0.09)
DEFAULT_PART_COLORS: dict[str, tuple[float, float, float]] = {
    "head": _SKIN, "hand": _SKIN, "lower_arm": _SKIN,
    "upper_arm": _SHIRT, "clavicle": _SHIRT, "torso": _SHIRT, "upper_waist": _SHIRT,
    "pelvis": _TROUSERS, "thigh": _TROUSERS, "shin": _TROUSERS, "foot": _SHOES,
}  # fmt: skip
"""sRGB albedo per body part: a shape's label (e.g. ``upper_waist``), else its body's name, with any
``left_`` / ``right_`` prefix removed, looked up here; other shapes keep Newton's ``shape_color``."""


@dataclass
class CameraConfig:
    """Image size and the tracking camera. Lengths in metres, angles in degrees."""

    width: int = 224
    height: int = 224
    fov_deg: float = 45.0
    """Vertical field of view."""
    offset: tuple[float, float, float] = (3.0, 0.0, 1.0)
    """Eye position relative to the world origin (the humanoid faces +x at rest: a frontal view)."""
    target_body: str = "pelvis"
    """Body whose origin the camera looks at, every frame: one of ``HumanoidSpec.body_names`` or a
    scene body's prim name (``HumanoidSim.scene_body_names``, e.g. a scene's ``object``)."""
    look_at_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Added to the look-at point [m], world frame."""
    look_at_humanoid: float = 0.0
    """Share of the way from the target's origin to the pelvis that the look-at point moves (a scene's
    object that rolls away would otherwise take the humanoid out of the picture)."""
    follow: bool = False
    """Shift the eye horizontally with the target (eye = target x, y + offset x, y; height offset z)."""
    uint8: bool = False
    """Return uint8 images in [0, 255] instead of float in [0, 1]."""


@dataclass
class ShadingConfig:
    """Light and colours. Colours sRGB in [0, 1]; ``light_dir`` points towards the light (world, z up)."""

    light_dir: tuple[float, float, float] = (0.55, 0.35, 1.0)
    light_intensity: float = 0.95
    ambient: float = 0.32
    shadows: bool = True
    silhouette: bool = False
    """Binary mask instead of shading: 1 where any shape is hit (the humanoid and scene objects)."""
    supersample: int = 1
    """Rays per pixel along each axis (2: 4 rays per pixel, anti-aliased edges)."""
    cull: bool = True
    """Screen-space culling (``kernels.render.compute_screen_bounds``): the same image, faster."""
    specular: float = 0.08
    checker_size: float = 1.0
    fog_distance: float = 40.0
    sky_zenith: tuple[float, float, float] = (0.36, 0.56, 0.86)
    sky_horizon: tuple[float, float, float] = (0.82, 0.88, 0.94)
    ground_a: tuple[float, float, float] = (0.62, 0.62, 0.58)
    ground_b: tuple[float, float, float] = (0.45, 0.46, 0.43)
    part_colors: dict[str, tuple[float, float, float]] = field(default_factory=lambda: dict(DEFAULT_PART_COLORS))
    object_color: tuple[float, float, float] | None = None
    """Albedo of shapes matching no part (scene objects); None keeps Newton's ``shape_color`` (a USD
    ``displayColor``, as the shipped scenes author)."""


def _leaf(label: str) -> str:
    return label.rstrip("/").split("/")[-1]


def _part(name: str) -> str:
    for prefix in ("left_", "right_"):
        if name.startswith(prefix):
            return name[len(prefix) :]
    return name


def _srgb_to_linear(c) -> np.ndarray:
    return np.asarray(c, dtype=np.float64) ** 2.2


_SUPPORTED = (rk.GEO_SPHERE, rk.GEO_CAPSULE, rk.GEO_ELLIPSOID, rk.GEO_CYLINDER, rk.GEO_BOX)
_VISIBLE, _SITE = 1, 8  # newton.ShapeFlags


class BatchRenderer:
    """Renders every world of a :class:`~anyskill.sim.HumanoidSim` at once (see the module docstring).

    Attributes after a render: ``hit_shape`` (N, H, W) int32 torch view, template shape index per
    pixel (-1: ground or sky); ``camera_pose`` (N, 7) torch view, camera transforms (p, q xyzw).
    ``shape_labels``, ``shape_body_names``: per template shape; the humanoid's shapes come first
    (``humanoid_shape_count`` of them), then the scene's.
    """

    def __init__(self, sim, camera: CameraConfig | None = None, shading: ShadingConfig | None = None):
        self.sim = sim
        self.camera = camera or CameraConfig()
        self.shading = shading or ShadingConfig()
        self.device = sim.device
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        spec = sim.spec
        scene_bodies = list(getattr(sim, "scene_body_names", []))
        if self.camera.target_body not in spec.body_names and self.camera.target_body not in scene_bodies:
            raise ValueError(f"CameraConfig.target_body {self.camera.target_body!r} is not one of the humanoid's "
                             f"{spec.body_names} or the scene's {scene_bodies}")
        if self.camera.width < 1 or self.camera.height < 1 or not 0.0 < self.camera.fov_deg < 180.0:
            raise ValueError(f"CameraConfig: bad image size or field of view {self.camera}")
        if self.shading.supersample < 1:
            raise ValueError(f"ShadingConfig.supersample must be >= 1, got {self.shading.supersample}")
        self.body_index_np = np.asarray(sim.body_index_np, dtype=np.int64)  # canonical body -> per-world body
        if self.camera.target_body in spec.body_names:
            self.target_body = int(self.body_index_np[spec.body_names.index(self.camera.target_body)])
        else:
            self.target_body = sim.scene_body(self.camera.target_body)
        self._build_template(sim.model)
        # one world's bodies in their authored pose: what render_poses draws for bodies it is not given
        self._authored_body_q = torch.as_tensor(sim.model.body_q.numpy()[: sim.bodies_per_world], device=self.torch_device)
        self._buffers: dict[str, wp.array] | None = None
        self._torch_stream: wp.Stream | None = None
        self.hit_shape: torch.Tensor | None = None
        self.camera_pose: torch.Tensor | None = None

    # ----------------------------------------------------------------------------- shapes
    def _build_template(self, model) -> None:
        """Shapes of world 0 (body indices made per-world) and global non-plane shapes, humanoid first."""
        typ = model.shape_type.numpy()
        world = model.shape_world.numpy()
        body = model.shape_body.numpy()
        flags = model.shape_flags.numpy()
        scale = model.shape_scale.numpy()
        xform = model.shape_transform.numpy()
        color = model.shape_color.numpy() if model.shape_color is not None else np.full((len(typ), 3), 0.5)
        labels = list(model.shape_label)
        body_labels = list(model.body_label)
        bpw = self.sim.bodies_per_world
        humanoid_bodies = set(int(b) for b in self.body_index_np)
        visible = np.isin(typ, _SUPPORTED) & ((flags & _VISIBLE) != 0) & ((flags & _SITE) == 0)
        world0 = np.flatnonzero(visible & (world == 0))
        glob = np.flatnonzero(visible & (world == -1))
        self._check_replicated(typ, world, body, visible, bpw)
        rows = []
        for s in list(world0) + list(glob):
            b = int(body[s])
            local = b if b >= 0 and world[s] == 0 else -1  # world 0's bodies are the first bpw of the model
            body_name = _leaf(body_labels[b]) if b >= 0 else ""
            part = self.shading.part_colors.get(_part(_leaf(labels[s])), self.shading.part_colors.get(_part(body_name)))
            rows.append(dict(index=int(s), body=local, humanoid=local in humanoid_bodies, label=_leaf(labels[s]),
                             body_name=body_name, color=part if part is not None else self._object_color(color[s])))  # fmt: skip
        rows.sort(key=lambda r: not r["humanoid"])  # stable: humanoid shapes first, in model order
        self.shape_count = len(rows)
        self.humanoid_shape_count = sum(r["humanoid"] for r in rows)
        self.shape_labels = [r["label"] for r in rows]
        self.shape_body_names = [r["body_name"] for r in rows]
        idx = np.array([r["index"] for r in rows], dtype=np.int64)
        dev = self.device
        self.shape_type = wp.array(typ[idx].astype(np.int32), dtype=wp.int32, device=dev)
        self.shape_body = wp.array(np.array([r["body"] for r in rows], dtype=np.int32), dtype=wp.int32, device=dev)
        self.shape_transform = wp.array(xform[idx].astype(np.float32), dtype=wp.transform, device=dev)
        self.shape_scale = wp.array(scale[idx].astype(np.float32), dtype=wp.vec3, device=dev)
        linear = _srgb_to_linear(np.array([r["color"] for r in rows], dtype=np.float64).reshape(-1, 3))
        self.shape_color = wp.array(linear.astype(np.float32), dtype=wp.vec3, device=dev)

    def _object_color(self, newton_color) -> tuple[float, float, float]:
        c = self.shading.object_color
        return tuple(float(v) for v in (newton_color if c is None else c))

    def _check_replicated(self, typ, world, body, visible, bpw) -> None:
        """The template is valid only if every world holds the same shapes on the same per-world bodies."""
        n = self.sim.num_worlds
        ref = None
        for w in (0, n - 1):
            s = np.flatnonzero(visible & (world == w))
            key = (typ[s].tolist(), np.where(body[s] >= 0, body[s] - w * bpw, -1).tolist())
            if ref is not None and key != ref:
                raise ValueError("BatchRenderer needs identical worlds (HumanoidSim replicates one world builder)")
            ref = key

    def _params(self, shape_count: int) -> rk.RenderParams:
        sh, cam = self.shading, self.camera
        p = rk.RenderParams()
        p.tan_half_fov = math.tan(math.radians(cam.fov_deg) / 2.0)
        p.supersample = int(sh.supersample)
        p.silhouette = int(bool(sh.silhouette))
        p.shadows = int(bool(sh.shadows))
        p.shape_count = int(shape_count)
        d = np.asarray(sh.light_dir, dtype=np.float64)
        p.light_dir = wp.vec3(*(d / np.linalg.norm(d)))
        p.light_color = wp.vec3(*([sh.light_intensity] * 3))
        p.ambient = wp.vec3(*([sh.ambient] * 3))
        p.sky_zenith = wp.vec3(*_srgb_to_linear(sh.sky_zenith))
        p.sky_horizon = wp.vec3(*_srgb_to_linear(sh.sky_horizon))
        p.ground_a = wp.vec3(*_srgb_to_linear(sh.ground_a))
        p.ground_b = wp.vec3(*_srgb_to_linear(sh.ground_b))
        p.checker_size = float(sh.checker_size)
        p.fog_distance = float(sh.fog_distance)
        p.specular = float(sh.specular)
        p.cull = int(bool(sh.cull))
        return p

    # ----------------------------------------------------------------------------- rendering
    def _buffers_for(self, n: int) -> dict[str, wp.array]:
        b = self._buffers
        if b is None or b["image"].shape[0] != n:
            h, w, dev = self.camera.height, self.camera.width, self.device
            b = self._buffers = dict(
                camera_pose=wp.zeros(n, dtype=wp.transform, device=dev),
                shape_pose=wp.zeros((n, max(self.shape_count, 1)), dtype=wp.transform, device=dev),
                image=wp.zeros((n, h, w), dtype=wp.vec3, device=dev),
                hit_shape=wp.zeros((n, h, w), dtype=wp.int32, device=dev),
                bounds=rk.allocate_bounds(n, self.shape_count, h, w, dev),
            )
        return b

    def _on_torch_stream(self):
        """Launch on torch's current CUDA stream, so the kernels are ordered after the torch ops that
        wrote their inputs and before those that read the images (HumanoidEnv makes it Warp's stream)."""
        if self.torch_device.type != "cuda":
            return contextlib.nullcontext()
        current = torch.cuda.current_stream(self.torch_device)
        if current.cuda_stream == wp.get_stream(self.device).cuda_stream:
            return contextlib.nullcontext()  # one stream already (HumanoidEnv's)
        # a Warp wrapper of a stream Warp already knows unregisters it when freed (a later graph capture
        # then fails with "unknown stream"): wrap each foreign torch stream once and keep the wrapper
        if self._torch_stream is None or self._torch_stream.cuda_stream != current.cuda_stream:
            self._torch_stream = wp.stream_from_torch(current)
        return wp.ScopedStream(self._torch_stream)

    def _render(self, body_q: wp.array, shape_count: int) -> torch.Tensor:
        n = body_q.shape[0]
        b = self._buffers_for(n)
        with self._on_torch_stream():
            rk.launch_camera_poses(body_q, self.target_body, self.camera.offset, b["camera_pose"], follow=self.camera.follow,
                                   look_at_offset=self.camera.look_at_offset, mix_body=int(self.body_index_np[0]),
                                   mix=self.camera.look_at_humanoid)  # fmt: skip
            if self.shape_count:
                rk.launch_shape_poses(body_q, self.shape_body, self.shape_transform, b["shape_pose"])
            rk.launch_render_worlds(b["camera_pose"], b["shape_pose"], self.shape_type, self.shape_scale, self.shape_color,
                                    self._params(shape_count), b["image"], b["hit_shape"],
                                    bounds=b["bounds"])  # fmt: skip
        self.hit_shape = wp.to_torch(b["hit_shape"])
        self.camera_pose = wp.to_torch(b["camera_pose"])
        image = wp.to_torch(b["image"])
        if self.camera.uint8:
            return (image * 255.0 + 0.5).to(torch.uint8)
        return image

    def render(self, state=None) -> torch.Tensor:
        """Images of every world of ``state`` (a Newton State of the sim's model; default ``sim.state_0``).

        Returns (num_worlds, height, width, 3) on the model's device: float in [0, 1] (a view of the
        renderer's buffer, overwritten by the next render) or uint8 with ``CameraConfig.uint8``.
        """
        s = self.sim
        body_q = s.views.body_q if state is None else state.body_q.reshape((s.num_worlds, s.bodies_per_world))
        return self._render(body_q, self.shape_count)

    def render_poses(self, body_q: torch.Tensor, *, order: str = "canonical") -> torch.Tensor:
        """Images of N body configurations that need not be in the simulator (e.g. reference motions).

        ``body_q`` (N, bodies, 7): body origin positions [m] and rotations (xyzw), world frame. With
        ``order="canonical"`` the bodies are ``HumanoidSpec.body_names`` (a ``MotionState``'s
        ``torch.cat([body_pos, body_rot], -1)``), optionally followed by the scene's bodies
        (``HumanoidSim.scene_body_names``, as ``HLCEnv.body_poses`` records them); without those only
        the humanoid is drawn (a scene target is then looked at in its authored pose). With
        ``order="sim"`` they are the simulator's per-world bodies and scene shapes are drawn too.
        Same output as :meth:`render`, N images.
        """
        if order not in ("canonical", "sim"):
            raise ValueError(f"order must be 'canonical' or 'sim', got {order!r}")
        body_q = body_q.to(self.torch_device, torch.float32)
        scene = np.asarray(getattr(self.sim, "scene_body_index_np", np.zeros(0, np.int64)), dtype=np.int64)
        humanoid = len(self.body_index_np)
        wants = (humanoid, humanoid + len(scene)) if order == "canonical" else (self.sim.bodies_per_world,)
        if body_q.ndim != 3 or body_q.shape[1] not in wants or body_q.shape[2] != 7:
            raise ValueError(f"body_q must be (N, {' or '.join(map(str, sorted(set(wants))))}, 7) for order={order!r}, "
                             f"got {tuple(body_q.shape)}")
        shape_count = self.shape_count
        if order == "canonical":
            with_scene = body_q.shape[1] > humanoid or not len(scene)
            shape_count = self.shape_count if with_scene else self.humanoid_shape_count
            full = self._authored_body_q[None].repeat(body_q.shape[0], 1, 1)  # bodies not given: their authored pose
            index = np.concatenate((self.body_index_np, scene))[: body_q.shape[1]]
            full[:, torch.as_tensor(index, device=self.torch_device)] = body_q
            body_q = full
        self._poses = body_q.contiguous()  # the Warp view below shares this memory: keep it alive
        return self._render(wp.from_torch(self._poses, dtype=wp.transform), shape_count)


def _same_stream(device):
    """Run torch on Warp's stream of ``device`` (CUDA), as HumanoidEnv does; nothing on the CPU."""
    if not str(device).startswith("cuda"):
        return contextlib.nullcontext()
    return torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device)))


def render_motion(frames, *, camera: CameraConfig | None = None, shading: ShadingConfig | None = None,
                  batch_size: int = 64, device: str | None = None, sim=None) -> torch.Tensor:  # fmt: skip
    """Render the frames of a clip through the simulator, ``batch_size`` frames as that many worlds at once.

    ``frames``: a :class:`~anyskill.motion.MotionState` (T frames; root state and joint angles are
    used: each batch is written with ``HumanoidSim.set_joint_state`` and posed by Newton's FK).
    Returns (T, height, width, 3) uint8 on the CPU (the one host copy, per batch, for writing files).
    """
    from .sim import HumanoidSim, SimConfig

    num = int(frames.root_pos.shape[0])
    sim = sim or HumanoidSim(SimConfig(num_worlds=max(1, min(batch_size, num)), device=device))
    cam = CameraConfig(**{**(camera or CameraConfig()).__dict__, "uint8": True})
    renderer = BatchRenderer(sim, cam, shading)
    tdev = wp.device_to_torch(sim.device)
    n = sim.num_worlds
    ids = torch.arange(n, device=tdev)
    out = []
    fields = ("root_pos", "root_rot", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_vel")
    with _same_stream(sim.device):  # torch writes the joint state that Warp's FK reads
        for start in range(0, num, n):
            rows = torch.arange(start, start + n).clamp(max=num - 1)  # the last batch repeats its final frame
            state = [getattr(frames, k)[rows.to(getattr(frames, k).device)].to(tdev, torch.float32) for k in fields]
            sim.set_joint_state(ids, *state)
            out.append(renderer.render()[: min(n, num - start)].cpu())
    return torch.cat(out)
