"""The simulated humanoid: a Newton model of N worlds built from USD, the MuJoCo solver, views.

``HumanoidSim`` owns the Newton model, states and control, and exposes them as zero-copy
Warp 2-D views ``(num_worlds, per_world)`` and torch views of the same memory. It maps the
simulator's body and DOF order to the canonical one (the MJCF's, which the motion data and
the policies use) by *name*: Newton's USD importer orders bodies depth-first in its own way.
The control step's kernels and CUDA-graph capture live with the env; this module only
advances physics (:meth:`simulate`) and resets worlds (:meth:`set_joint_state`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import warp as wp

from .asset import HumanoidSpec, load_humanoid_spec
from .kernels.resets import restore_masked_columns, world_mask_to_articulations, zero_masked_rows
from .paths import humanoid_usd_path
from .rotations import quat_rotate

__all__ = ["PDMode", "SimConfig", "HumanoidSim", "resolve_device", "model_dof_names"]


class PDMode(str, enum.Enum):
    """Where the PD law is integrated."""

    IMPLICIT = "implicit"
    """Targets go to the solver's joint actuators; MuJoCo's implicitfast integrator treats damping implicitly."""
    EXPLICIT = "explicit"
    """Our kernel computes clamped torques each substep and the solver applies them as joint forces."""


@dataclass
class SimConfig:
    """Physics settings. Rates in Hz; ``device`` None picks CUDA when present, else the CPU."""

    num_worlds: int = 16
    device: str | None = None
    physics_hz: int = 120
    control_hz: int = 30
    asset_path: str | None = None
    scene_paths: tuple[str, ...] = ()
    self_collisions: bool = True
    pd_mode: PDMode = PDMode.IMPLICIT
    solver_iterations: int = 10
    line_search_iterations: int = 5
    nconmax: int | None = 64
    njmax: int | None = 200
    integrator: str = "implicitfast"
    cone: str = "pyramidal"

    @property
    def substeps(self) -> int:
        if self.physics_hz % self.control_hz:
            raise ValueError(f"SimConfig: physics_hz {self.physics_hz} is not a multiple of control_hz {self.control_hz}")
        return self.physics_hz // self.control_hz


def resolve_device(device: str | None) -> str:
    """'cuda:0' when Warp sees a GPU and none was asked for, else the given device (or 'cpu')."""
    if device is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    return device


def _leaf(label: str) -> str:
    return label.rstrip("/").split("/")[-1]


def model_dof_names(builder_or_model, spec: HumanoidSpec) -> list[str | None]:
    """Name of each per-world DOF of a Newton builder/model (None for the free root's), by body + axis.

    Works for models imported from the USD or the MJCF alike: a DOF is the spec's hinge whose
    body is the joint's child (by name) and whose axis equals the DOF's axis.
    """
    by_body_axis = {(d.body, tuple(np.round(d.axis, 6))): d.name for d in spec.dofs}
    labels = list(builder_or_model.body_label)
    joint_child = np.asarray(_to_numpy(builder_or_model.joint_child))
    qd_start = np.asarray(_to_numpy(builder_or_model.joint_qd_start))
    axes = np.asarray(_to_numpy(builder_or_model.joint_axis)).reshape(-1, 3)
    names: list[str | None] = []
    for j in range(len(joint_child)):
        body = _leaf(labels[joint_child[j]])
        for d in _joint_span(qd_start, j, len(axes)):
            names.append(by_body_axis.get((body, tuple(np.round(axes[d], 6)))))
    return names


def _joint_span(starts, j: int, total: int) -> range:
    """Coordinate (or DOF) indices of joint ``j`` from the per-joint ``starts``; ``total`` ends the last."""
    return range(int(starts[j]), int(starts[j + 1]) if j + 1 < len(starts) else int(total))


def _to_numpy(x):
    return x.numpy() if hasattr(x, "numpy") else x


@dataclass
class _Views:
    """Zero-copy (num_worlds, per_world) views of one Newton state."""

    joint_q: wp.array
    joint_qd: wp.array
    body_q: wp.array
    body_qd: wp.array


class HumanoidSim:
    """N worlds of the humanoid on a ground plane, stepped by Newton's MuJoCo solver."""

    def __init__(self, cfg: SimConfig, spec: HumanoidSpec | None = None):
        import newton

        self.cfg = cfg
        self.spec = spec or load_humanoid_spec()
        self.device = resolve_device(cfg.device)
        self.num_worlds = cfg.num_worlds
        self.substeps = cfg.substeps
        self.dt = 1.0 / cfg.physics_hz
        asset = Path(cfg.asset_path) if cfg.asset_path else humanoid_usd_path()
        if not asset.is_file():
            raise FileNotFoundError(f"humanoid USD {asset} not found (run `make assets` to write it)")

        world = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(world)
        world.add_usd(str(asset), enable_self_collisions=cfg.self_collisions)
        humanoid_joints = world.joint_count
        for scene in cfg.scene_paths:
            if not Path(scene).is_file():
                raise FileNotFoundError(f"SimConfig.scene_paths: scene USD {scene} not found")
            world.add_usd(str(scene))
        # a scene body on a joint to the world (a hinged door, a welded pillar) comes in outside any
        # articulation, and Newton's FK only poses articulations: give each such joint its own
        orphans = [j for j in range(humanoid_joints, world.joint_count) if world.joint_articulation[j] < 0]
        for j in orphans:
            world.add_articulation([j], label=f"scene_{world.body_label[world.joint_child[j]]}")
        self._name_maps(world)
        self._scene_maps(world, humanoid_joints)
        if cfg.pd_mode == PDMode.EXPLICIT:
            for d in self._hinge_qd:
                world.joint_target_ke[d] = 0.0
                world.joint_target_kd[d] = 0.0
                world.joint_target_mode[d] = int(newton.JointTargetMode.EFFORT)

        builder = newton.ModelBuilder()
        builder.replicate(world, cfg.num_worlds)
        builder.add_ground_plane()
        self.model = builder.finalize(device=self.device)
        self.solver = newton.solvers.SolverMuJoCo(
            self.model,
            iterations=cfg.solver_iterations,
            ls_iterations=cfg.line_search_iterations,
            nconmax=cfg.nconmax,
            njmax=cfg.njmax,
            integrator=cfg.integrator,
            cone=cfg.cone,
        )
        self._quiet_iteration_warnings()
        self.state_0 = self.model.state()
        self.state_1 = self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.model.joint_q, self.model.joint_qd, self.state_0)
        self.views = self._views(self.state_0)
        self._state_views = {id(self.state_0): self.views, id(self.state_1): self._views(self.state_1)}
        n = self.num_worlds
        self.joint_target_q = self.control.joint_target_q.reshape((n, self.coords_per_world))
        self.joint_f = self.control.joint_f.reshape((n, self.dofs_per_world))
        self.body_com = self.model.body_com.reshape((n, self.bodies_per_world))
        self._reset_mask = wp.zeros(n, dtype=wp.bool, device=self.device)
        self._articulation_mask = wp.zeros(self.model.articulation_count, dtype=wp.bool, device=self.device)
        tdev = wp.device_to_torch(self.device)
        self._dof_q_index_t = torch.as_tensor(self.dof_q_index_np, dtype=torch.long, device=tdev)
        self._dof_qd_index_t = torch.as_tensor(self.dof_qd_index_np, dtype=torch.long, device=tdev)
        self._root_com_t = wp.to_torch(self.body_com)[:, int(self.body_index_np[0])]

    def _quiet_iteration_warnings(self) -> None:
        """MuJoCo-Warp prints a line whenever any world hits the solver's iteration cap; with
        thousands of flailing worlds that is every step. Capacity overflows (contacts,
        constraints) still warn."""
        opt = getattr(getattr(self.solver, "mjw_model", None), "opt", None)
        if opt is not None and hasattr(opt, "warn_overflow"):
            import mujoco_warp as mjw

            opt.warn_overflow = int(opt.warn_overflow) & ~int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)

    # ----------------------------------------------------------------------------- layout
    def _name_maps(self, world) -> None:
        spec = self.spec
        self.bodies_per_world = world.body_count
        self.coords_per_world = world.joint_coord_count
        self.dofs_per_world = world.joint_dof_count
        sim_body_names = [_leaf(label) for label in world.body_label]
        missing = [b for b in spec.body_names if b not in sim_body_names]
        if missing:
            raise ValueError(f"USD humanoid lacks bodies {missing} of {spec.source}")
        self.body_index_np = np.array([sim_body_names.index(b) for b in spec.body_names], dtype=np.int32)
        names = model_dof_names(world, spec)
        missing = [d for d in spec.dof_names if d not in names]
        if missing:
            raise ValueError(f"USD humanoid lacks DOFs {missing} of {spec.source}")
        self._hinge_qd = [names.index(d) for d in spec.dof_names]
        qd_start = list(world.joint_qd_start)
        q_start = list(world.joint_q_start)
        qd_to_q = {}
        for j in range(world.joint_count):
            extra = (q_start[j] - qd_start[j])
            for d in _joint_span(qd_start, j, world.joint_dof_count):
                qd_to_q[d] = d + extra
        self.dof_qd_index_np = np.array(self._hinge_qd, dtype=np.int32)
        self.dof_q_index_np = np.array([qd_to_q[d] for d in self._hinge_qd], dtype=np.int32)
        root_joint = [j for j in range(world.joint_count) if world.joint_child[j] == self.body_index_np[0]]
        if not root_joint or int(world.joint_type[root_joint[0]]) != 4:  # JointType.FREE
            raise ValueError("USD humanoid's root body has no free joint")
        self.root_q_start = q_start[root_joint[0]]
        self.root_qd_start = qd_start[root_joint[0]]

    def _scene_maps(self, world, humanoid_joints: int) -> None:
        """Scene bodies (per-world indices, labels) and the coordinates of the scene's joints with their
        authored values, which every reset of a world restores."""
        humanoid = set(int(b) for b in self.body_index_np)
        self.scene_body_index_np = np.array([b for b in range(world.body_count) if b not in humanoid], dtype=np.int32)
        self.scene_body_names = [_leaf(world.body_label[b]) for b in self.scene_body_index_np]
        q_start, qd_start = list(world.joint_q_start), list(world.joint_qd_start)
        q_cols: list[int] = []
        qd_cols: list[int] = []
        for j in range(humanoid_joints, world.joint_count):
            q_cols += _joint_span(q_start, j, world.joint_coord_count)
            qd_cols += _joint_span(qd_start, j, world.joint_dof_count)
        q0 = np.asarray(world.joint_q, dtype=np.float32)
        qd0 = np.asarray(world.joint_qd, dtype=np.float32)
        dev = self.device
        self._scene_q_cols = wp.array(np.array(q_cols, dtype=np.int32), dtype=wp.int32, device=dev)
        self._scene_q0 = wp.array(q0[q_cols] if q_cols else np.zeros(0, np.float32), dtype=wp.float32, device=dev)
        self._scene_qd_cols = wp.array(np.array(qd_cols, dtype=np.int32), dtype=wp.int32, device=dev)
        self._scene_qd0 = wp.array(qd0[qd_cols] if qd_cols else np.zeros(0, np.float32), dtype=wp.float32, device=dev)

    def scene_body(self, name: str) -> int:
        """Per-world index of the scene body whose prim is called ``name`` (the last path element)."""
        if name not in self.scene_body_names:
            raise ValueError(f"no scene body {name!r}; the scene's bodies: {self.scene_body_names or 'none'}")
        return int(self.scene_body_index_np[self.scene_body_names.index(name)])

    def _views(self, state) -> _Views:
        n = self.num_worlds
        return _Views(
            joint_q=state.joint_q.reshape((n, self.coords_per_world)),
            joint_qd=state.joint_qd.reshape((n, self.dofs_per_world)),
            body_q=state.body_q.reshape((n, self.bodies_per_world)),
            body_qd=state.body_qd.reshape((n, self.bodies_per_world)),
        )

    def latest_views(self) -> _Views:
        """Views of the state the next solver step starts from. Between the substeps of :meth:`simulate`
        that is the other buffer every second substep; :attr:`views` (the buffer whole control steps
        end in) is only right before and after."""
        return self._state_views[id(self.state_0)]

    def index_arrays(self) -> dict[str, wp.array]:
        """Canonical -> simulator index maps on the device: body_index (B), dof_q_index, dof_qd_index (D)."""
        dev = self.device
        return {
            "body_index": wp.array(self.body_index_np, dtype=wp.int32, device=dev),
            "dof_q_index": wp.array(self.dof_q_index_np, dtype=wp.int32, device=dev),
            "dof_qd_index": wp.array(self.dof_qd_index_np, dtype=wp.int32, device=dev),
        }

    # ----------------------------------------------------------------------------- stepping
    def simulate(self, pre_substep=None) -> None:
        """Advance one control step (``substeps`` solver steps); ``pre_substep()`` runs before each.

        States are swapped per substep; with an odd count the result is copied back so
        :attr:`state_0` (and every view of it) always holds the latest state.
        """
        for _ in range(self.substeps):
            if pre_substep is not None:
                pre_substep()
            self.solver.step(self.state_0, self.state_1, self.control, None, self.dt)
            self.state_0, self.state_1 = self.state_1, self.state_0
        if self.substeps % 2:
            self.state_1.assign(self.state_0)
            self.state_0, self.state_1 = self.state_1, self.state_0

    def set_joint_state(self, world_ids: torch.Tensor, root_pos, root_rot, root_lin_vel, root_ang_vel, dof_pos, dof_vel) -> None:
        """Place worlds ``world_ids`` (long, on device) in the given canonical state and update body poses by FK.

        Root linear velocity is the pelvis origin's [m/s] (world frame); Newton's free joint takes
        the velocity of the body's centre of mass, converted here.
        """
        if world_ids.numel() == 0:
            return
        jq = wp.to_torch(self.views.joint_q)
        jqd = wp.to_torch(self.views.joint_qd)
        qs, ds = self.root_q_start, self.root_qd_start
        ids = world_ids.long()
        jq[ids, qs : qs + 3] = root_pos
        jq[ids, qs + 3 : qs + 7] = root_rot
        v_com = root_lin_vel + torch.cross(root_ang_vel, quat_rotate(root_rot, self._root_com_t[ids]), dim=-1)
        jqd[ids, ds : ds + 3] = v_com
        jqd[ids, ds + 3 : ds + 6] = root_ang_vel
        jq[ids[:, None], self._dof_q_index_t[None, :]] = dof_pos
        jqd[ids[:, None], self._dof_qd_index_t[None, :]] = dof_vel
        mask = wp.to_torch(self._reset_mask)
        mask.zero_()
        mask[ids] = True
        self.refresh_reset_worlds(self._reset_mask)

    def refresh_reset_worlds(self, mask: wp.array) -> None:
        """After joint state was written for the worlds in ``mask`` (num_worlds,) bool: scene objects
        back to their authored state, body poses by FK (of every articulation in those worlds: the
        humanoid and the scene's), and MuJoCo's warm start forgotten so a diverged world cannot
        poison its next episode."""
        import newton

        n = self.num_worlds
        if self._scene_q_cols.shape[0]:
            wp.launch(restore_masked_columns, dim=(n, self._scene_q_cols.shape[0]), device=self.device,
                      inputs=[mask, self._scene_q_cols, self._scene_q0, self.views.joint_q])
        if self._scene_qd_cols.shape[0]:
            wp.launch(restore_masked_columns, dim=(n, self._scene_qd_cols.shape[0]), device=self.device,
                      inputs=[mask, self._scene_qd_cols, self._scene_qd0, self.views.joint_qd])
        wp.launch(world_mask_to_articulations, dim=self.model.articulation_count,
                  inputs=[mask, self.model.articulation_world], outputs=[self._articulation_mask], device=self.device)
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=self._articulation_mask)
        warm = getattr(getattr(self.solver, "mjw_data", None), "qacc_warmstart", None)
        if warm is not None and warm.ndim == 2 and warm.shape[0] == self.num_worlds:
            wp.launch(zero_masked_rows, dim=warm.shape, inputs=[mask, warm], device=self.device)
