"""The vectorized humanoid environment (rsl-rl ``VecEnv``): PD control, observations, resets.

One control step (30 Hz) is, in order and all on the device: actions -> PD targets
(``kernels.pd_control``), ``substeps`` solver steps, canonical state gather and observations
(``kernels.observations``), termination (``kernels.termination``), then resets of the worlds
that finished (``kernels.resets``: reference-state init from motion frames, or the rest pose)
and their observations. On CUDA the whole step is captured once in a CUDA graph and replayed:
no host round trip per step. The env gives no task reward (zeros):
style rewards (LLC) and text rewards (HLC) are added by the learners that wrap it.

Observations are returned *after* resets, as rsl-rl expects; the rows each finished world had
before its reset are in ``extras["observations_before_reset"]`` (what a discriminator needs
for the last transition of an episode).

The root velocity in the observations is the simulator's instantaneous one, unless the motion library
measures the clips' as backward differences (``MotionLib(root_velocity="step")``): then the env measures
the simulator's the same way, as the root's displacement and turn over the last control step (a world
just reset: its start state's velocity), so that the discriminator compares like with like.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

from rsl_rl.env import VecEnv

from ..kernels import observations as obs_kernels
from ..kernels import pd_control, resets, termination
from ..sim import HumanoidSim, PDMode, SimConfig

__all__ = ["DOWN_HEAD_HEIGHT", "FALL_HEAD_HEIGHT", "EnvConfig", "HumanoidEnv"]

FALL_HEAD_HEIGHT = 0.15
"""[m] The paper's fall rule: a world whose head is lower has fallen and is reset (``min_body_height``)."""

DOWN_HEAD_HEIGHT = 0.5
"""[m] A humanoid whose head is lower than this is *down*: lying, collapsed or crawling on the ground.
The head is lower in only 0.42% of the 93 clips' frames (push-ups, crawls; 0.65% before ``MotionLib``
lifted them 4.9 cm onto their soles); the shipped LLC's
collapsed humanoids lie with it at 0.22-0.45 m. Measured by the evaluations, never a termination by
default in train-text: the paper's fall rule (head under 0.15 m) misses a humanoid lying on its side or front
(train-llc ends episodes there)."""


@dataclass
class EnvConfig:
    """Episode, observation and reset settings; lengths in control steps, heights in metres."""

    sim: SimConfig = field(default_factory=SimConfig)
    episode_length: int = 300  # control steps (10 s at 30 Hz), then a time-out
    key_bodies: tuple[str, ...] = ("right_hand", "left_hand", "right_foot", "left_foot")  # observed relative to the root
    min_body_height: dict[str, float] = field(default_factory=lambda: {"head": FALL_HEAD_HEIGHT})  # a body below its height = a fall
    termination_min_steps: int = 2  # falls count from this episode step on
    fall_rule_armed: bool = False  # a body's min height counts once it has been above it this episode (crawl starts)
    max_joint_speed: float = 200.0  # [rad/s] faster = diverged (reset and counted)
    max_root_distance: float = 1000.0  # [m] farther = diverged
    reset_mode: str = "reference"  # "reference": motion frames (needs a MotionLib); "default": the rest pose
    reference_init_prob: float = 1.0  # in "reference" mode, the share of resets from motion frames (AMP's hybrid init)
    reference_centered: bool = False  # motion-frame starts at the world origin (x, y = 0; the clip's heading kept)
    default_root_height: float = 0.89  # [m] pelvis height of the rest pose (feet on the ground)
    seed: int = 0  # seeds the device-side reset sampling
    action_range_scale: float = 0.7  # PD target range = offset +- scale x joint range (AMP)
    cuda_graph: bool = True


class HumanoidEnv(VecEnv):
    """N humanoid worlds; actions (num_envs, 28) in [-1, 1]; observations (num_envs, 105)."""

    def __init__(self, cfg: EnvConfig, motion_lib=None, sim: HumanoidSim | None = None):
        self.cfg = cfg
        self.sim = sim or HumanoidSim(cfg.sim)
        self.spec = self.sim.spec
        self.motion_lib = motion_lib
        if cfg.reset_mode not in ("reference", "default"):
            raise ValueError(f"EnvConfig.reset_mode must be 'reference' or 'default', got {cfg.reset_mode!r}")
        if cfg.reset_mode == "reference" and motion_lib is None:
            raise ValueError("EnvConfig.reset_mode='reference' needs a MotionLib (or use reset_mode='default')")
        # the clips' root velocities as backward differences -> the simulator's measured over the step, alike
        self.step_root_velocity = motion_lib is not None and getattr(motion_lib, "root_velocity", "data") == "step"
        self.num_envs = self.sim.num_worlds
        self.num_actions = len(self.spec.dofs)
        self.max_episode_length = cfg.episode_length
        self.wp_device = self.sim.device
        self.device = str(wp.device_to_torch(self.wp_device))
        if self.device.startswith("cuda"):
            # One stream for torch and Warp: ordering without syncs, and Warp can capture graphs on it.
            torch.cuda.set_stream(wp.stream_to_torch(wp.get_stream(self.wp_device)))
        self._build_buffers()
        self._graph = None
        self.reset()
        if cfg.cuda_graph and self.device.startswith("cuda"):
            with wp.ScopedCapture(self.wp_device) as capture:
                self._control_step()
            self._graph = capture.graph

    # ----------------------------------------------------------------------------- buffers
    def _build_buffers(self) -> None:
        spec, n, dev = self.spec, self.num_envs, self.wp_device
        names = spec.body_names
        for b in list(self.cfg.key_bodies) + list(self.cfg.min_body_height):
            if b not in names:
                raise ValueError(f"EnvConfig names body {b!r}, not one of the humanoid's {names}")
        self.idx = self.sim.index_arrays()
        joints = [b for b in spec.bodies if b.dofs]
        dof_counts = [len(b.dofs) for b in joints]
        starts = np.cumsum([0] + dof_counts)[:-1]
        self.joint_dof_start = wp.array(starts.astype(np.int32), dtype=wp.int32, device=dev)
        self.joint_dof_count = wp.array(dof_counts, dtype=wp.int32, device=dev)
        self.key_body_index = wp.array([names.index(b) for b in self.cfg.key_bodies], dtype=wp.int32, device=dev)
        self.num_obs = obs_kernels.observation_size(dof_counts, self.num_actions, len(self.cfg.key_bodies))
        self.obs_velocity_columns = obs_kernels.velocity_columns(dof_counts, self.num_actions)
        heights = np.full(len(names), -np.inf, dtype=np.float32)
        for b, h in self.cfg.min_body_height.items():
            heights[names.index(b)] = h
        self.body_min_height = wp.array(heights, dtype=wp.float32, device=dev)
        lim = spec.dof_limits()
        offset, scale = pd_control.action_offset_scale(lim[:, 0], lim[:, 1], self.cfg.action_range_scale)
        self.action_offset = wp.array(offset.astype(np.float32), dtype=wp.float32, device=dev)
        self.action_scale = wp.array(scale.astype(np.float32), dtype=wp.float32, device=dev)
        f32 = lambda vals: wp.array(np.array(vals, dtype=np.float32), dtype=wp.float32, device=dev)  # noqa: E731
        self.dof_ke = f32([d.stiffness for d in spec.dofs])
        self.dof_kd = f32([d.damping for d in spec.dofs])
        self.dof_effort_limit = f32([d.effort_limit for d in spec.dofs])

        d, b = self.num_actions, len(names)
        self.actions = wp.zeros((n, d), dtype=wp.float32, device=dev)
        self.root_pos = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.root_rot = wp.zeros(n, dtype=wp.quat, device=dev)
        self.root_lin_vel = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.root_ang_vel = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.dof_pos = wp.zeros((n, d), dtype=wp.float32, device=dev)
        self.dof_vel = wp.zeros((n, d), dtype=wp.float32, device=dev)
        self.body_pos = wp.zeros((n, b), dtype=wp.vec3, device=dev)
        self.obs = wp.zeros((n, self.num_obs), dtype=wp.float32, device=dev)
        self.prev_root_pos = wp.zeros(n, dtype=wp.vec3, device=dev)  # the root at the start of the control step
        self.prev_root_rot = wp.zeros(n, dtype=wp.quat, device=dev)
        self.root_velocity_from_step = wp.zeros(n, dtype=wp.bool, device=dev)  # False: just reset, keep its state's
        self._episode_length = wp.zeros(n, dtype=wp.int32, device=dev)
        self.terminated = wp.zeros(n, dtype=wp.bool, device=dev)
        self.truncated = wp.zeros(n, dtype=wp.bool, device=dev)
        self.diverged = wp.zeros(n, dtype=wp.bool, device=dev)
        self.divergence_count = wp.zeros(1, dtype=wp.int32, device=dev)
        # per world and body: above its min height at some step of this episode (EnvConfig.fall_rule_armed; else
        # a placeholder, so that the captured step allocates nothing)
        self.fall_armed = wp.zeros((n, b) if self.cfg.fall_rule_armed else (1, 1), dtype=wp.bool, device=dev)
        self.obs_before_reset = wp.zeros((n, self.num_obs), dtype=wp.float32, device=dev)
        self.force_reset = wp.zeros(n, dtype=wp.bool, device=dev)
        self.reset_mask = wp.zeros(n, dtype=wp.bool, device=dev)
        self.reset_clip = wp.full(n, -1, dtype=wp.int32, device=dev)
        self.reset_time = wp.zeros(n, dtype=wp.float32, device=dev)
        self.reset_counter = wp.zeros(1, dtype=wp.int32, device=dev)
        self._motion_table = self._build_motion_table()
        t = wp.to_torch
        self.actions_t, self.obs_t, self.obs_before_reset_t = t(self.actions), t(self.obs), t(self.obs_before_reset)
        self.force_reset_t, self.reset_clip_t, self.reset_time_t = t(self.force_reset), t(self.reset_clip), t(self.reset_time)
        self.terminated_t, self.truncated_t, self.diverged_t = t(self.terminated), t(self.truncated), t(self.diverged)
        self.body_pos_t = t(self.body_pos)
        self.head_index = names.index("head") if "head" in names else None

    @property
    def head_height_t(self) -> torch.Tensor:
        """(N,) head height above the ground [m] of every world now (see :data:`DOWN_HEAD_HEIGHT`)."""
        if self.head_index is None:
            raise ValueError(f"this humanoid has no body named 'head' ({self.spec.body_names})")
        return self.body_pos_t[:, self.head_index, 2]

    @property
    def down_t(self) -> torch.Tensor:
        """(N,) bool: the world is *down* now, its head under :data:`DOWN_HEAD_HEIGHT`."""
        return self.head_height_t < DOWN_HEAD_HEIGHT

    def _build_motion_table(self) -> list:
        """The motion frames as Warp arrays, in ``kernels.resets.reset_worlds`` argument order."""
        dev, d = self.wp_device, self.num_actions
        if self.motion_lib is None or self.cfg.reset_mode == "default":
            empty = lambda dtype, shape=0: wp.zeros(shape, dtype=dtype, device=dev)  # noqa: E731
            return [empty(wp.float32), empty(wp.int32), empty(wp.int32), empty(wp.float32), empty(wp.float32),
                    empty(wp.vec3), empty(wp.quat), empty(wp.vec3), empty(wp.vec3), empty(wp.float32, (0, d)),
                    empty(wp.float32, (0, d)), empty(wp.float32, (0, d)), wp.zeros(d, dtype=wp.float32, device=dev)]
        tab = {k: v.to(self.device).contiguous() for k, v in self.motion_lib.frame_table().items()}
        self._motion_tensors = tab  # the Warp views below share this memory: keep it alive
        dtypes = {"root_pos": wp.vec3, "root_rot": wp.quat, "root_lin_vel": wp.vec3, "root_ang_vel": wp.vec3,
                  "clip_start": wp.int32, "clip_num_frames": wp.int32}
        order = ("clip_cdf", "clip_start", "clip_num_frames", "clip_fps", "clip_duration", "root_pos", "root_rot",
                 "root_lin_vel", "root_ang_vel", "dof_pos", "dof_next", "dof_vel", "dof_center")
        return [wp.from_torch(tab[k], dtype=dtypes.get(k, wp.float32)) for k in order]

    def set_start_weights(self, weights: torch.Tensor) -> None:
        """Draw reference starts' clips by ``weights`` (C,) from now on (in place: the captured step sees it).
        The library's own weights are ``motion_lib.weights``; latents and D's windows are not affected."""
        if self.motion_lib is None or self.cfg.reset_mode != "reference":
            raise ValueError("set_start_weights needs reference starts (reset_mode='reference' and a MotionLib)")
        cdf = self._motion_tensors["clip_cdf"]
        weights = torch.as_tensor(weights, device=cdf.device, dtype=torch.float64).flatten()
        if weights.shape != cdf.shape or not torch.isfinite(weights).all() or (weights < 0).any() or weights.sum() <= 0:
            raise ValueError(f"start weights must be {tuple(cdf.shape)} finite, >= 0 and not all 0")
        c = torch.cumsum(weights, 0)
        cdf.copy_((c / c[-1]).float())

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """(num_envs,) int32 steps since each world's reset (shares memory with the kernels)."""
        return wp.to_torch(self._episode_length)

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        wp.to_torch(self._episode_length).copy_(value)

    # ----------------------------------------------------------------------------- stepping
    def _refresh_observations(self) -> None:
        s, i = self.sim, self.idx
        obs_kernels.launch_gather_humanoid_state(
            s.views.body_q, s.views.body_qd, s.body_com, s.views.joint_q, s.views.joint_qd,
            i["body_index"], i["dof_q_index"], i["dof_qd_index"],
            self.root_pos, self.root_rot, self.root_lin_vel, self.root_ang_vel, self.dof_pos, self.dof_vel, self.body_pos,
        )
        if self.step_root_velocity:
            wp.launch(obs_kernels.step_root_velocity, dim=self.num_envs, device=self.wp_device,
                      inputs=[self.prev_root_pos, self.prev_root_rot, self.root_pos, self.root_rot, self.root_velocity_from_step,
                              float(self.cfg.sim.control_hz)],
                      outputs=[self.root_lin_vel, self.root_ang_vel])
        obs_kernels.launch_humanoid_observations(
            self.root_pos, self.root_rot, self.root_lin_vel, self.root_ang_vel, self.dof_pos, self.dof_vel, self.body_pos,
            self.joint_dof_start, self.joint_dof_count, self.key_body_index, self.obs,
        )

    def _apply_torques(self) -> None:
        i, v = self.idx, self.sim.latest_views()  # runs between substeps: the state being stepped
        pd_control.launch_pd_torques(
            self.actions, self.action_offset, self.action_scale, i["dof_q_index"], i["dof_qd_index"],
            self.dof_ke, self.dof_kd, self.dof_effort_limit, v.joint_q, v.joint_qd, self.sim.joint_f,
        )

    def _control_step(self) -> None:
        """Everything of one control step that runs on the device (the part captured in a graph)."""
        if self.step_root_velocity:
            wp.copy(self.prev_root_pos, self.root_pos)
            wp.copy(self.prev_root_rot, self.root_rot)
            wp.launch(obs_kernels.set_flags, dim=self.num_envs, inputs=[self.root_velocity_from_step, True], device=self.wp_device)
        if self.sim.cfg.pd_mode == PDMode.EXPLICIT:
            self.sim.simulate(pre_substep=self._apply_torques)
        else:
            pd_control.launch_pd_targets(self.actions, self.action_offset, self.action_scale, self.idx["dof_q_index"], self.sim.joint_target_q)
            self.sim.simulate()
        self._refresh_observations()
        c = self.cfg
        termination.launch_termination(
            self.body_pos, self.body_min_height, self.sim.views.joint_q, self.sim.views.joint_qd,
            max_episode_length=c.episode_length, min_steps=c.termination_min_steps, max_joint_speed=c.max_joint_speed,
            max_root_distance=c.max_root_distance, episode_length=self._episode_length, terminated=self.terminated,
            truncated=self.truncated, diverged=self.diverged, divergence_count=self.divergence_count,
            armed=self.fall_armed, arm=c.fall_rule_armed,
        )
        wp.copy(self.obs_before_reset, self.obs)
        self._reset_finished(use_done_flags=True)

    def _reset_finished(self, use_done_flags: bool) -> None:
        """Reset worlds that finished this step (and those in ``force_reset``), then refresh observations."""
        s, c = self.sim, self.cfg
        prob = c.reference_init_prob if c.reset_mode == "reference" else 0.0
        wp.launch(
            resets.reset_worlds,
            dim=self.num_envs,
            inputs=[self.terminated, self.truncated, self.force_reset, int(use_done_flags), c.seed, self.reset_counter,
                    prob, int(c.reference_centered), c.default_root_height, *self._motion_table, s.root_q_start, s.root_qd_start,
                    int(s.body_index_np[0]), self.idx["dof_q_index"], self.idx["dof_qd_index"], s.body_com],
            outputs=[s.views.joint_q, s.views.joint_qd, self._episode_length, self.reset_mask, self.reset_clip, self.reset_time],
            device=self.wp_device,
        )
        wp.launch(resets.advance_counter, dim=1, inputs=[self.reset_counter], device=self.wp_device)
        if self.cfg.fall_rule_armed:
            wp.launch(termination.disarm_reset_worlds, dim=self.fall_armed.shape, inputs=[self.reset_mask, self.fall_armed],
                      device=self.wp_device)
        if self.step_root_velocity:
            wp.launch(obs_kernels.clear_masked, dim=self.num_envs, inputs=[self.reset_mask, self.root_velocity_from_step],
                      device=self.wp_device)
        s.refresh_reset_worlds(self.reset_mask)
        self._refresh_observations()

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": self.obs_t}, batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Advance all worlds one control step; finished worlds come back reset. actions: (num_envs, num_actions)."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must be ({self.num_envs}, {self.num_actions}), got {tuple(actions.shape)}")
        self.actions_t.copy_(actions)
        if self._graph is not None:
            wp.capture_launch(self._graph)
        else:
            self._control_step()
        dones = self.terminated_t | self.truncated_t
        extras = {
            "time_outs": self.truncated_t.clone(),
            "observations_before_reset": self.obs_before_reset_t.clone(),
            "log": {"/fall_rate": (self.terminated_t & ~self.diverged_t).float().mean()},
        }
        rewards = torch.zeros(self.num_envs, device=self.device)
        return self.get_observations(), rewards, dones, extras

    def restart_reset_sampling(self, offset: int = 0) -> None:
        """Make the next resets draw the same starts as the first ones after construction (world w's
        n-th reset from then on is the same every time): for evaluations that compare policies.
        ``offset`` > 0 gives another such family of starts (the reset RNG is keyed by this counter)."""
        self.reset_counter.fill_(int(offset))

    def reset_sampling_position(self) -> int:
        """Where the reset RNG's counter is (to go back to it with ``restart_reset_sampling``)."""
        return int(self.reset_counter.numpy()[0])

    def divergence_total(self) -> int:
        """Worlds reset for numerical divergence since the env was built (reads the device counter)."""
        return int(self.divergence_count.numpy()[0])

    # ----------------------------------------------------------------------------- resets
    def reset(self, world_ids: torch.Tensor | None = None) -> TensorDict:
        """Reset ``world_ids`` (all when None; indices, or a (N,) bool mask, which needs no host sync on a GPU)
        the way finished worlds are: motion frames or the rest pose."""
        self.force_reset_t.zero_()
        if world_ids is None:
            self.force_reset_t.fill_(True)
        elif world_ids.dtype == torch.bool:
            self.force_reset_t.copy_(world_ids)
        else:
            self.force_reset_t[world_ids.to(self.device)] = True
        self._reset_finished(use_done_flags=False)
        self.force_reset_t.zero_()
        return self.get_observations()

    def reset_to(self, world_ids: torch.Tensor, state) -> TensorDict:
        """Put worlds in ``state`` (anything with root_pos/rot/lin_vel/ang_vel, dof_pos/vel; e.g. a MotionState)."""
        fields = ("root_pos", "root_rot", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_vel")
        values = [getattr(state, f).to(self.device, torch.float32) for f in fields]
        self.sim.set_joint_state(world_ids.to(self.device), *values)
        wp.to_torch(self.root_velocity_from_step)[world_ids.to(self.device)] = False  # the given velocities
        if self.cfg.fall_rule_armed:
            wp.to_torch(self.fall_armed)[world_ids.to(self.device)] = False
        self.episode_length_buf[world_ids] = 0
        self._refresh_observations()
        return self.get_observations()
