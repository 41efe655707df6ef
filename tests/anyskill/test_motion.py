"""MotionLib: loading and validation, the DOF decomposition, FK, interpolation, sampling, categories."""

from __future__ import annotations

import copy
import json
import math
import shutil
import time
from collections import Counter

import numpy as np
import pytest
import torch

from anyskill import rotations as r
from anyskill.asset import load_humanoid_spec
from anyskill.motion import ACTIONS, CATEGORIES_PATH, LOCOMOTION, MotionDataError, MotionLib, load_categories
from anyskill.paths import DataNotFoundError, data_root

torch.set_num_threads(1)
WALK = "h_amp_humanoid_walk.npz"  # 40 frames, a loop


@pytest.fixture(scope="module")
def motions_dir():
    try:
        return data_root() / "motions"
    except DataNotFoundError as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="module")
def spec():
    return load_humanoid_spec()


@pytest.fixture(scope="module")
def lib(motions_dir, spec):
    t0 = time.perf_counter()
    out = MotionLib(motions_dir, spec=spec)
    print(f"\nMotionLib: {out.num_clips} clips, {int(out.num_frames.sum())} frames loaded in {time.perf_counter() - t0:.2f} s")
    return out


def _angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return r.quat_angle(r.quat_mul(a, r.quat_conjugate(b)))


# --------------------------------------------------------------------------------------- loading


def test_loads_every_clip_of_the_index(lib, motions_dir):
    index = json.loads((motions_dir / "index.json").read_text())
    assert lib.num_clips == len(index) == 93
    assert lib.clip_names == [e["file"] for e in index]
    assert lib.num_frames.tolist() == [e["frames"] for e in index]
    torch.testing.assert_close(lib.fps, torch.tensor([e["fps"] for e in index]))
    torch.testing.assert_close(lib.durations, (lib.num_frames - 1) / lib.fps)
    assert lib.loops.tolist() == [e["tag"] == "loop" for e in index]
    assert lib.dof_names == load_humanoid_spec().dof_names and len(lib.dof_names) == 28


def test_root_state_and_velocities_are_the_data(lib, motions_dir):
    c = lib.clip_names.index(WALK)
    with np.load(motions_dir / WALK, allow_pickle=False) as z:
        raw = {k: z[k] for k in z.files}
    f = lib.clip_frames(c)
    lift = torch.tensor([0.0, 0.0, float(lib.ground_lift[c])])
    torch.testing.assert_close(f.root_pos, torch.as_tensor(raw["root_translation"]) + lift)
    torch.testing.assert_close(f.root_lin_vel, torch.as_tensor(raw["global_velocity"][:, 0]))
    torch.testing.assert_close(f.root_ang_vel, torch.as_tensor(raw["global_angular_velocity"][:, 0]))
    assert float(_angle(f.root_rot, torch.as_tensor(raw["local_rotation_xyzw"][:, 0])).max()) < 1e-3


def test_root_velocities_by_differences_are_exact_for_uniform_motion_and_near_the_data(motions_dir, spec):
    """``root_velocity="differences"``: central differences of the root's positions and rotations (the data's
    own are Gaussian-smoothed); exact for a root moving and turning at a constant rate, near the data's on a walk."""
    from anyskill import rotations as rot
    from anyskill.motion import root_velocity_differences

    t = torch.arange(20, dtype=torch.float64) / 30.0
    pos = torch.stack((1.5 * t, -0.5 * t, torch.full_like(t, 0.9)), -1)
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64), dim=0)
    q = rot.quat_from_axis_angle(axis.expand(20, 3), 2.0 * t)  # 2 rad/s about axis
    lin, ang = root_velocity_differences(pos, q, 30.0)
    torch.testing.assert_close(lin, torch.tensor([1.5, -0.5, 0.0], dtype=torch.float64).expand(20, 3))
    torch.testing.assert_close(ang, 2.0 * axis.expand(20, 3))
    lib = MotionLib(motions_dir, spec, clips=[WALK], root_velocity="differences")
    f = lib.clip_frames(0)
    want = root_velocity_differences(f.root_pos.double(), f.root_rot.double(), float(lib.fps[0]))
    torch.testing.assert_close(f.root_lin_vel, want[0].float(), atol=1e-5, rtol=0)
    torch.testing.assert_close(f.root_ang_vel, want[1].float(), atol=1e-4, rtol=0)
    data = MotionLib(motions_dir, spec, clips=[WALK]).clip_frames(0)
    speed = float(data.root_lin_vel.norm(dim=-1).mean())
    assert speed > 0.5  # a walk
    assert 0.0 < float((f.root_lin_vel - data.root_lin_vel).norm(dim=-1).mean()) < 0.3 * speed  # smoothed, not another signal
    assert lib.motion_options == {"ground_clearance": lib.ground_clearance, "root_velocity": "differences"}
    with pytest.raises(ValueError, match="root_velocity"):
        MotionLib(motions_dir, spec, clips=[WALK], root_velocity="smooth")


def test_step_root_velocities_are_backward_differences(motions_dir, spec):
    """``root_velocity="step"``: frame t against frame t-1 (frame 0 against frame 1), what the env measures in the
    simulator with such a library; exact for uniform motion, and on a clip the central differences half a frame later."""
    from anyskill import rotations as rot
    from anyskill.motion import root_velocity_differences

    t = torch.arange(20, dtype=torch.float64) / 30.0
    pos = torch.stack((1.5 * t, -0.5 * t * t, torch.full_like(t, 0.9)), -1)  # y accelerates: backward != central
    axis = torch.nn.functional.normalize(torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64), dim=0)
    q = rot.quat_from_axis_angle(axis.expand(20, 3), 2.0 * t)
    lin, ang = root_velocity_differences(pos, q, 30.0, backward=True)
    torch.testing.assert_close(lin[1:], (pos[1:] - pos[:-1]) * 30.0)
    torch.testing.assert_close(lin[0], lin[1])
    torch.testing.assert_close(ang, 2.0 * axis.expand(20, 3))
    central, _ = root_velocity_differences(pos, q, 30.0)
    assert float((lin[1:-1] - central[1:-1]).abs().max()) > 1e-3  # not the central ones
    lib = MotionLib(motions_dir, spec, clips=[WALK], root_velocity="step")
    f = lib.clip_frames(0)
    torch.testing.assert_close(f.root_lin_vel[1:], (f.root_pos[1:] - f.root_pos[:-1]) * float(lib.fps[0]), atol=1e-4, rtol=0)
    assert lib.motion_options["root_velocity"] == "step"


def test_clips_are_lifted_so_that_a_flat_foot_stands_on_the_floor(lib, motions_dir, spec):
    """The data grounds the lowest joint (the ankle) at 1 mm; the foot box reaches 5 cm below it."""
    foot = spec.body("right_foot").geoms[0]
    assert spec.foot_clearance() == pytest.approx(foot.half_extents[2] - foot.pos[2]) == pytest.approx(0.05)
    raw = MotionLib(motions_dir, spec, clips=[WALK], ground_clearance=0.0)
    assert float(raw.ground_lift[0]) == 0.0 and float(raw.all_frames().body_pos[..., 2].min()) < 0.01
    c = lib.clip_names.index(WALK)
    assert float(lib.ground_lift[c]) == pytest.approx(spec.foot_clearance() - float(raw.all_frames().body_pos[..., 2].min()))
    f = lib.clip_frames(c)
    assert float(f.body_pos[..., 2].min()) == pytest.approx(spec.foot_clearance(), abs=1e-6)
    torch.testing.assert_close(f.body_pos[..., :2], raw.all_frames().body_pos[..., :2])
    high = MotionLib(motions_dir, spec, clips=[WALK], ground_clearance=-1.0)  # already clear of the floor: left alone
    assert float(high.ground_lift[0]) == 0.0
    from anyskill.rewards.pose_captioner import HEIGHT_ZERO  # the captioner measures heights from the lift

    torch.testing.assert_close(lib.ground_lift, torch.full((lib.num_clips,), HEIGHT_ZERO), atol=1e-4, rtol=0)


# ------------------------------------------------------------------------------------ kinematics


def test_fk_hand_computed_rest_pose_and_90_degree_shoulder(lib):
    root = torch.tensor([[0.0, 0.0, 1.0]])
    dof = torch.zeros(2, 28)
    dof[1, lib.dof_names.index("right_shoulder_y")] = math.pi / 2
    local = lib.dof_to_local_rot(dof)
    pos, rot_ = lib.forward_kinematics(root.expand(2, 3), r.quat_identity((2,)), local)
    hand = lib.body_names.index("right_hand")
    shoulder = torch.tensor([0.0, 0.0, 1.0 + 0.236151]) + torch.tensor([-0.02405, -0.18311, 0.2435])
    torch.testing.assert_close(pos[0, hand], shoulder + torch.tensor([0.0, 0.0, -0.274788 - 0.258947]))
    # Ry(+90 deg) turns the hanging arm (-z) to -x.
    torch.testing.assert_close(pos[1, hand], shoulder + torch.tensor([-0.274788 - 0.258947, 0.0, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(rot_[0], r.quat_identity((15,)))


def test_dof_decomposition_reproduces_the_clips_fk(lib):
    fr = lib._frames
    local = lib.dof_to_local_rot(fr["dof_pos"], fr["root_rot"])
    pos, _ = lib.forward_kinematics(fr["root_pos"], fr["root_rot"], local)
    err = (pos - fr["body_pos"]).norm(dim=-1)
    print(f"\nFK of rebuilt local rotations vs data FK, all {err.shape[0]} frames: max {float(err.max()):.2e} m")
    assert float(err.max()) < 1e-4
    hands = [lib.body_names.index(n) for n in ("right_hand", "left_hand")]
    assert float(r.quat_angle(fr["local_rot"][:, hands]).max()) < 1e-6  # the data's hands never rotate


def test_local_rot_to_dof_is_the_load_time_decomposition(lib):
    c = lib.clip_names.index("h_t_Zombie_Walk.npz")
    f = lib.clip_frames(c)
    torch.testing.assert_close(lib.local_rot_to_dof(f.local_rot.double()).float(), f.dof_pos, atol=1e-5, rtol=0)


def test_angles_lie_in_their_joint_range_window_and_limits_report(lib):
    lo, hi = lib.dof_limits[:, 0], lib.dof_limits[:, 1]
    mid = 0.5 * (lo + hi)
    dof = lib._frames["dof_pos"]
    assert float((dof - mid).abs().max()) <= math.pi + 1e-4
    report = lib.joint_limit_report()
    over = [x for x in report if x["frames_over"]]
    total = int(lib.num_frames.sum())
    n_over = sum(x["frames_over"] for x in report)
    print(f"\njoint limits: {len(over)}/{lib.num_clips} clips, {n_over}/{total} frames exceed a limit by > 1e-4 rad")
    per_dof = Counter(x["worst_dof"] for x in over)
    print(f"  worst DOF per clip: {dict(per_dof.most_common())}")
    for x in sorted(over, key=lambda x: -x["max_excess_deg"])[:10]:
        frames = f"{x['frames_over']:5d}/{x['frames']:5d} frames"
        print(f"  {x['clip']:45s} {frames}, max {x['max_excess_deg']:6.1f} deg ({x['worst_dof']})")
    assert [x["clip"] for x in report] == lib.clip_names and [x["frames"] for x in report] == lib.num_frames.tolist()
    # A known answer: every angle of every clip mid-range, then the right knee 0.1 rad over its upper limit in 3
    # frames of the walk, the left elbow 0.05 rad under its lower one in one of those frames (a smaller excess, a
    # DOF before the knee: not the worst) and the knee 5e-5 rad over (within the 1e-4 rad tolerance) in another.
    c = lib.clip_names.index(WALK)
    s = int(lib._start[c])
    knee, elbow = lib.dof_names.index("right_knee"), lib.dof_names.index("left_elbow")
    known = mid.expand_as(dof).clone()
    known[s + 5 : s + 8, knee] = hi[knee] + 0.1
    known[s + 6, elbow] = lo[elbow] - 0.05
    known[s + 20, knee] = hi[knee] + 5e-5
    fake = copy.copy(lib)
    fake._frames = {**lib._frames, "dof_pos": known}
    rep = fake.joint_limit_report()
    assert [x["frames_over"] for x in rep] == [3 if i == c else 0 for i in range(lib.num_clips)]
    assert [x["max_excess_deg"] for x in rep[:c] + rep[c + 1 :]] == [0.0] * (lib.num_clips - 1)
    assert rep[c]["worst_dof"] == "right_knee"
    assert rep[c]["max_excess_deg"] == pytest.approx(math.degrees(0.1), abs=1e-3)  # 5.73 deg


def test_dof_vel_is_the_finite_difference_of_the_angles(lib):
    c = lib.clip_names.index(WALK)
    f = lib.clip_frames(c)
    fd = torch.gradient(f.dof_pos.double(), spacing=1.0 / float(lib.fps[c]), dim=0)[0]
    torch.testing.assert_close(f.dof_vel.double(), fd, atol=1e-2, rtol=0)


def test_dof_vel_has_no_spikes_from_wraps_or_branch_switches(lib, spec):
    """Each joint's angular velocity from its ``dof_vel`` (the Euler-rate Jacobian of the stored angles) against the
    rotation of its local frame between neighbouring frames (the data's quaternions, no angles involved).

    A plain bound on |dof_vel| cannot tell spikes from motion: on the 93 clips it reaches 70.6 rad/s (h_t_74_06, a
    foot turning 2.2 rad per frame and back), while a 2 pi wrap under central differences at 30 fps is ~94 rad/s and
    a pi branch switch ~47. Nor can the stored angles' steps: they jump by up to 3.7 rad between frames (branch
    switches and wraps, by design). Here a wrap misplaces omega by 2 pi * fps / 2 = 94 rad/s and a switch
    (a + pi, pi - b, c + pi) by over 20 rad/s unless the middle angle is within 0.37 rad of gimbal lock (where a
    switch barely turns the joint); on the data the largest mismatch is 7.2 rad/s where both neighbouring steps
    turn the joint by under 0.5 rad (all but 440 of 302,736 joint frames; beyond, finite differences mean nothing).
    Central differences of the stored angles themselves (what a spike would come from) fail by far."""
    fr = lib._frames
    dof, local = fr["dof_pos"].double(), fr["local_rot"].double()
    g = torch.arange(dof.shape[0])
    clip = torch.repeat_interleave(torch.arange(lib.num_clips), lib.num_frames)
    start, end = lib._start[clip], lib._start[clip] + lib.num_frames[clip] - 1
    nxt, prv = (g + 1).minimum(end), (g - 1).maximum(start)
    rate = lib.fps.double()[clip] / (nxt - prv)  # 1 / the time between the neighbours

    def turn(b: int, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:  # rotation vector taking frame j's local rotation to frame i's
        return r.quat_to_exp_map(r.quat_mul(local[i, b], r.quat_conjugate(local[j, b])))

    def mismatch(vel: torch.Tensor) -> float:  # largest |omega from vel - omega from the quaternions| [rad/s], smooth frames
        worst, col = 0.0, 0
        for b, body in enumerate(spec.bodies):
            n = len(body.dofs)
            if not n:
                continue
            fwd, bwd = turn(b, nxt, g), turn(b, g, prv)
            omega = (fwd + bwd) * rate[:, None]  # parent frame
            if n == 3:  # R = Rx(a) Ry(b) Rz(c): omega = a' x + b' Rx(a) y + c' Rx(a) Ry(b) z
                a, bb = dof[:, col], dof[:, col + 1]
                da, db, dc = vel[:, col], vel[:, col + 1], vel[:, col + 2]
                from_vel = torch.stack((da + dc * bb.sin(), db * a.cos() - dc * a.sin() * bb.cos(),
                                        db * a.sin() + dc * a.cos() * bb.cos()), -1)  # fmt: skip
            else:  # a hinge: its twist rate (the data's elbows and knees do not swing)
                axis = torch.tensor(body.dofs[0].axis, dtype=torch.float64)
                from_vel, omega = vel[:, col, None] * axis, (omega @ axis)[:, None] * axis
            col += n
            smooth = torch.maximum(fwd.norm(dim=-1), bwd.norm(dim=-1)) < 0.5
            worst = max(worst, float((from_vel - omega).norm(dim=-1)[smooth].max()))
        assert col == len(lib.dof_names)
        return worst

    worst = mismatch(fr["dof_vel"].double())
    naive = mismatch((dof[nxt] - dof[prv]) * rate[:, None])
    print(f"\nlargest |omega(dof_vel) - omega(quaternions)|: {worst:.2f} rad/s (central differences of the stored "
          f"angles: {naive:.0f}); largest |dof_vel| {float(fr['dof_vel'].abs().max()):.1f} rad/s")
    assert worst < 20.0  # rad/s: 2.8x the data's 7.2, under a wrap's 94 or a switch's 20+ (away from gimbal lock)
    assert naive > 50.0  # the stored angles do wrap and switch: the check sees it


# -------------------------------------------------------------------------------- interpolation


def test_state_at_exact_frames_equals_the_frames(lib):
    ids = torch.arange(lib.num_clips).repeat_interleave(3)
    frames = torch.stack([torch.zeros(lib.num_clips), torch.ones(lib.num_clips), (lib.num_frames - 1).float()], 1)
    frames = frames.reshape(-1).long()
    keep = ~(lib.loops[ids] & (frames == lib.num_frames[ids] - 1))  # a loop's end time is the next cycle's start
    ids, frames = ids[keep], frames[keep]
    st = lib.state_at(ids, frames / lib.fps[ids])
    g = lib._start[ids] + frames
    fr = lib._frames
    for key in ("root_pos", "root_lin_vel", "root_ang_vel", "dof_pos", "dof_vel"):
        torch.testing.assert_close(getattr(st, key), fr[key][g], atol=2e-4, rtol=1e-4, msg=key)
    assert float(_angle(st.root_rot, fr["root_rot"][g]).max()) < 1e-3
    assert float((st.body_pos - fr["body_pos"][g]).norm(dim=-1).max()) < 1e-4
    assert float(_angle(st.local_rot[:, 1:], fr["local_rot"][g][:, 1:]).max()) < 1e-3


def test_state_at_midpoint_blends_neighbours(lib):
    c = lib.clip_names.index(WALK)
    fps = float(lib.fps[c])
    st = lib.state_at(torch.tensor([c]), torch.tensor([10.5 / fps]))
    f = lib.clip_frames(c)
    torch.testing.assert_close(st.root_pos[0], 0.5 * (f.root_pos[10] + f.root_pos[11]))
    torch.testing.assert_close(st.dof_pos[0], 0.5 * (f.dof_pos[10] + f.dof_pos[11]), atol=1e-5, rtol=0)
    half = r.slerp(f.root_rot[10], f.root_rot[11], 0.5)
    assert float(_angle(st.root_rot[0], half)) < 1e-5
    between = 0.5 * (f.body_pos[10] + f.body_pos[11])
    assert float((st.body_pos[0] - between).norm(dim=-1).max()) < 5e-3


def test_loop_clips_wrap_with_root_travel_and_others_clamp(lib):
    c_loop, c_pass = lib.clip_names.index(WALK), lib.clip_names.index("h_t_Mma_Kick.npz")
    d_loop, d_pass = float(lib.durations[c_loop]), float(lib.durations[c_pass])
    ids = torch.tensor([c_loop, c_loop, c_pass, c_pass])
    st = lib.state_at(ids, torch.tensor([5 / 30, d_loop + 5 / 30, d_pass + 3.0, -1.0]))
    f = lib.clip_frames(c_loop)
    shift = (f.root_pos[-1] - f.root_pos[0]) * torch.tensor([1.0, 1.0, 0.0])
    torch.testing.assert_close(st.root_pos[1], st.root_pos[0] + shift)
    torch.testing.assert_close(st.dof_pos[1], st.dof_pos[0])
    end = lib.state_at(torch.tensor([c_loop]), torch.tensor([d_loop]))
    torch.testing.assert_close(end.root_pos[0], f.root_pos[0] + shift)
    k = lib.clip_frames(c_pass)
    torch.testing.assert_close(st.root_pos[2], k.root_pos[-1])
    torch.testing.assert_close(st.root_pos[3], k.root_pos[0])


def test_state_at_is_vectorised_over_thousands_of_worlds(lib):
    gen = torch.Generator().manual_seed(0)
    ids = lib.sample_clips(4096, generator=gen)
    times = lib.sample_times(ids, generator=gen)
    t0 = time.perf_counter()
    st = lib.state_at(ids, times)
    dt = time.perf_counter() - t0
    print(f"\nstate_at for 4096 samples: {dt * 1e3:.1f} ms (CPU, 1 thread)")
    shapes = dict(root_pos=(3,), root_rot=(4,), root_lin_vel=(3,), root_ang_vel=(3,), dof_pos=(28,), dof_vel=(28,),
                  body_pos=(15, 3), body_rot=(15, 4), local_rot=(15, 4))  # fmt: skip
    for key, shape in shapes.items():
        value = getattr(st, key)
        assert value.shape == (4096, *shape) and value.dtype == torch.float32, key
        assert torch.isfinite(value).all(), key
    assert dt < 1.0


# -------------------------------------------------------------------------------------- sampling


def test_category_weights_sum_to_one_and_balance_categories(lib):
    assert float(lib.weights.sum()) == pytest.approx(1.0)
    per_category: dict = {}
    for w, cat in zip(lib.weights.tolist(), lib.categories):
        per_category[cat] = per_category.get(cat, 0.0) + w
    assert len(per_category) >= 8
    for total in per_category.values():
        assert total == pytest.approx(1.0 / len(per_category))
    a, b = ("move_around", "usual"), ("act_in_place", "usual")
    counts = Counter(lib.categories)
    ratio = lib.weights[lib.categories.index(a)] / lib.weights[lib.categories.index(b)]
    assert float(ratio) == pytest.approx(counts[b] / counts[a])  # inverse category frequency


def test_sample_clips_follows_the_weights_and_is_reproducible(lib):
    ids = lib.sample_clips(50_000, generator=torch.Generator().manual_seed(3))
    again = lib.sample_clips(50_000, generator=torch.Generator().manual_seed(3))
    assert torch.equal(ids, again)
    freq = torch.bincount(ids, minlength=lib.num_clips).float() / ids.numel()
    assert float((freq - lib.weights).abs().max()) < 0.01


def test_sample_times_stay_in_the_truncated_clip(lib):
    ids = torch.arange(lib.num_clips).repeat(20)
    t = lib.sample_times(ids, truncate=0.5, generator=torch.Generator().manual_seed(4))
    assert float(t.min()) >= 0.0
    assert bool((t <= (lib.durations[ids] - 0.5).clamp_min(0.0) + 1e-6).all())


def test_uniform_and_duration_weighting(motions_dir, spec):
    clips = [WALK, "h_t_Mma_Kick.npz"]
    uniform = MotionLib(motions_dir, spec=spec, clips=clips, weighting="uniform")
    torch.testing.assert_close(uniform.weights, torch.tensor([0.5, 0.5]))
    duration = MotionLib(motions_dir, spec=spec, clips=clips, weighting="duration")
    torch.testing.assert_close(duration.weights, duration.durations / duration.durations.sum())


def test_category_file_covers_every_clip(lib):
    raw = json.loads(CATEGORIES_PATH.read_text())
    assert raw["how_decided"]
    cats = load_categories()
    assert sorted(cats) == sorted(lib.clip_names)
    assert all(loc in LOCOMOTION and act in ACTIONS for loc, act in cats.values())
    print(f"\ncategories: {dict(Counter(cats.values()).most_common())}")


def test_stick_figure_png_and_gif(lib, tmp_path):
    from anyskill.viz import render_stick_figure_gif, render_stick_figure_png

    pos = lib.clip_frames(lib.clip_names.index(WALK)).body_pos
    png = render_stick_figure_png(pos, lib.parent_indices, tmp_path / "walk.png", num_frames=2, body_names=lib.body_names)
    gif = render_stick_figure_gif(pos[:3], lib.parent_indices, tmp_path / "walk.gif", fps=lib.fps[:1], title="walk")
    assert png.stat().st_size > 1000 and gif.stat().st_size > 1000


# ----------------------------------------------------------------------------------- bad inputs


def _clip_folder(tmp_path, motions_dir, change=None, fps_in_index=30.0):
    """A one-clip motion folder (the walk) in tmp_path, its arrays edited by ``change(dict)``."""
    folder = tmp_path / "motions"
    folder.mkdir()
    shutil.copy(motions_dir / "skeleton.json", folder / "skeleton.json")
    with np.load(motions_dir / WALK, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    if change is not None:
        change(arrays)
    np.savez(folder / WALK, **arrays)
    entry = {"file": WALK, "frames": 40, "fps": fps_in_index, "seconds": 1.333, "tag": "loop"}
    (folder / "index.json").write_text(json.dumps([entry]))
    return folder


def _set(key, value_fn):
    def change(a):
        a[key] = value_fn(a[key])

    return change


def _nan(x):
    x = x.copy()
    x[3, 0, 1] = np.nan
    return x


def _drop(key):
    return lambda a: a.pop(key)


BAD = {
    "wrong shape": (_set("root_translation", lambda x: x[:, :2]), "root_translation"),
    "too few bodies": (_set("local_rotation_xyzw", lambda x: x[:, :14]), "local_rotation_xyzw"),
    "NaN": (_set("global_velocity", _nan), "global_velocity"),
    "missing field": (_drop("global_angular_velocity"), "global_angular_velocity"),
    "extra field": (lambda a: a.update(extra=np.zeros(3, np.float32)), "extra"),
    "wrong dtype": (_set("root_translation", lambda x: x.astype(np.int32)), "root_translation"),
    "non-unit quaternion": (_set("local_rotation_xyzw", lambda x: x * 1.01), "local_rotation_xyzw"),
    "offsets differ": (_set("local_translation", lambda x: x * 1.1), "local_translation"),
    "fps differs": (_set("fps", lambda x: np.float32(60.0)), "fps"),
    "pickled object": (_set("fps", lambda x: np.array([{"evil": 1}], dtype=object)), "npz"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_broken_clip_is_rejected_naming_file_and_field(tmp_path, motions_dir, spec, case):
    change, field = BAD[case]
    folder = _clip_folder(tmp_path, motions_dir, change)
    with pytest.raises(MotionDataError) as err:
        MotionLib(folder, spec=spec, weighting="uniform")
    message = str(err.value)
    assert WALK in message and field in message, message


def test_fps_mismatch_with_index(tmp_path, motions_dir, spec):
    folder = _clip_folder(tmp_path, motions_dir, fps_in_index=25.0)
    with pytest.raises(MotionDataError, match="'fps'.*index.json"):
        MotionLib(folder, spec=spec, weighting="uniform")


def test_skeleton_names_must_be_the_assets(tmp_path, motions_dir, spec):
    folder = _clip_folder(tmp_path, motions_dir)
    skeleton = json.loads((folder / "skeleton.json").read_text())
    skeleton["node_names"][3] = "r_upper_arm"
    (folder / "skeleton.json").write_text(json.dumps(skeleton))
    with pytest.raises(MotionDataError, match=r"skeleton\.json.*'node_names'"):
        MotionLib(folder, spec=spec, weighting="uniform")


def test_missing_folder_clip_file_and_unknown_names(tmp_path, motions_dir, spec):
    with pytest.raises(DataNotFoundError, match=f"{tmp_path / 'nowhere'}.*ANYSKILL_DATA"):
        MotionLib(tmp_path / "nowhere", spec=spec)
    folder = _clip_folder(tmp_path, motions_dir)
    with pytest.raises(MotionDataError, match="no clip"):
        MotionLib(folder, spec=spec, clips=["nope.npz"], weighting="uniform")
    (folder / WALK).unlink()
    with pytest.raises(MotionDataError, match=f"{WALK}.*does not exist"):
        MotionLib(folder, spec=spec, weighting="uniform")


def test_category_weighting_needs_every_clip_categorised(tmp_path, motions_dir, spec):
    folder = _clip_folder(tmp_path, motions_dir)
    cats = tmp_path / "cats.json"
    cats.write_text(json.dumps({"how_decided": "test", "clips": {}}))
    with pytest.raises(MotionDataError, match=f"cats.json.*{WALK}"):
        MotionLib(folder, spec=spec, categories_path=cats)
    assert MotionLib(folder, spec=spec, categories_path=cats, weighting="uniform").categories == [None]
