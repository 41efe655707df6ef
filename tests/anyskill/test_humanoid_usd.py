"""The USD humanoid is the MJCF humanoid: same kinematics, masses, gains, limits — matched by name."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from anyskill.asset import load_humanoid_spec
from anyskill.humanoid_usd import write_humanoid_usd
from anyskill.paths import humanoid_mjcf_path, humanoid_usd_path
from anyskill.sim import model_dof_names

newton = pytest.importorskip("newton")


def _leaf(label: str) -> str:
    return label.rstrip("/").split("/")[-1]


@pytest.fixture(scope="module")
def spec():
    return load_humanoid_spec()


@pytest.fixture(scope="module")
def models(spec):
    usd = newton.ModelBuilder()
    usd.add_usd(str(humanoid_usd_path()))
    mjcf = newton.ModelBuilder()
    mjcf.add_mjcf(str(humanoid_mjcf_path()))
    return usd.finalize(device="cpu"), mjcf.finalize(device="cpu")


def _dof_map(model, spec) -> dict[str, int]:
    names = model_dof_names(model, spec)
    return {n: i for i, n in enumerate(names) if n is not None}


def _body_map(model) -> dict[str, int]:
    return {_leaf(label): i for i, label in enumerate(model.body_label)}


class TestAssetFile:
    def test_committed_usd_is_what_the_script_writes(self, spec, tmp_path):
        fresh = write_humanoid_usd(spec, tmp_path / "humanoid.usda").read_text()
        committed = humanoid_usd_path().read_text()
        assert fresh == committed, "assets_usd/humanoid.usda is stale: run `make assets`"


class TestSameHumanoid:
    def test_same_bodies_and_dofs(self, models, spec):
        usd, mjcf = models
        assert sorted(_body_map(usd)) == sorted(_body_map(mjcf)) == sorted(spec.body_names)
        assert sorted(_dof_map(usd, spec)) == sorted(_dof_map(mjcf, spec)) == sorted(spec.dof_names)

    def test_same_masses_and_inertia(self, models):
        usd, mjcf = models
        bu, bm = _body_map(usd), _body_map(mjcf)
        mu, mm = usd.body_mass.numpy(), mjcf.body_mass.numpy()
        iu, im = usd.body_inertia.numpy(), mjcf.body_inertia.numpy()
        cu, cm = usd.body_com.numpy(), mjcf.body_com.numpy()
        for name in bm:
            assert mu[bu[name]] == pytest.approx(mm[bm[name]], rel=1e-5), name
            np.testing.assert_allclose(iu[bu[name]], im[bm[name]], rtol=1e-4, atol=1e-7, err_msg=name)
            np.testing.assert_allclose(cu[bu[name]], cm[bm[name]], atol=1e-6, err_msg=name)

    def test_gains_limits_armature_torque_limits_match_the_mjcf(self, models, spec):
        usd, _ = models
        dm = _dof_map(usd, spec)
        ke, kd = usd.joint_target_ke.numpy(), usd.joint_target_kd.numpy()
        lo, hi = usd.joint_limit_lower.numpy(), usd.joint_limit_upper.numpy()
        arm, eff = usd.joint_armature.numpy(), usd.joint_effort_limit.numpy()
        for d in spec.dofs:
            i = dm[d.name]
            assert ke[i] == pytest.approx(d.stiffness, rel=1e-5), d.name
            assert kd[i] == pytest.approx(d.damping, rel=1e-5), d.name
            assert lo[i] == pytest.approx(d.lower, abs=1e-6) and hi[i] == pytest.approx(d.upper, abs=1e-6), d.name
            assert arm[i] == pytest.approx(d.armature, rel=1e-5), d.name
            assert eff[i] == pytest.approx(d.effort_limit, rel=1e-6), d.name
        # the abdomen's PD gains are the MJCF's 1000 / 100 (not passive springs)
        assert ke[dm["abdomen_x"]] == pytest.approx(1000.0) and kd[dm["abdomen_x"]] == pytest.approx(100.0)

    def test_forward_kinematics_agree_for_random_configurations(self, models, spec):
        usd, mjcf = models
        rng = np.random.default_rng(0)
        du, dmj = _dof_map(usd, spec), _dof_map(mjcf, spec)
        bu, bm = _body_map(usd), _body_map(mjcf)
        lim = spec.dof_limits()
        for trial in range(20):
            angles = rng.uniform(lim[:, 0], lim[:, 1]) if trial else np.zeros(len(spec.dofs))
            root = np.concatenate([rng.normal(size=3), rng.normal(size=4)])
            root[3:] /= np.linalg.norm(root[3:])
            poses = []
            for model, dmap in ((usd, du), (mjcf, dmj)):
                q = model.joint_q.numpy().copy()
                q[:7] = root  # free root joint first in both (x, y, z, qx, qy, qz, qw)
                for k, name in enumerate(spec.dof_names):
                    q[dmap[name] + 1] = angles[k]  # one coordinate per hinge after the 7-coordinate root
                state = model.state()
                newton.eval_fk(model, wp.array(q, dtype=float, device="cpu"), model.joint_qd, state)
                poses.append(state.body_q.numpy())
            for name in spec.body_names:
                np.testing.assert_allclose(poses[0][bu[name], :3], poses[1][bm[name], :3], atol=1e-4, err_msg=f"{name}, trial {trial}")
