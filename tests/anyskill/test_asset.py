"""The MJCF reader: the humanoid's numbers, and clear errors for bad files."""

from __future__ import annotations

import math

import pytest

from anyskill.asset import AssetError, load_humanoid_spec
from anyskill.paths import humanoid_mjcf_path


class TestSpec:
    def test_amp_humanoid_counts_and_order(self):
        spec = load_humanoid_spec()
        assert len(spec.bodies) == 15 and len(spec.dofs) == 28
        assert spec.dof_names[:4] == ["abdomen_x", "abdomen_y", "abdomen_z", "neck_x"]
        assert spec.parent_indices[:4] == [-1, 0, 1, 1]

    def test_gains_limits_and_gear_come_from_the_mjcf(self):
        knee = next(d for d in load_humanoid_spec().dofs if d.name == "right_knee")
        assert (knee.stiffness, knee.damping, knee.armature, knee.effort_limit) == (500.0, 50.0, 0.02, 150.0)
        assert knee.lower == 0.0 and knee.upper == pytest.approx(math.radians(160.0))
        assert knee.axis == (0.0, 1.0, 0.0)


class TestBadInput:
    def test_missing_file_is_named(self, tmp_path):
        with pytest.raises(AssetError, match="nothere.xml"):
            load_humanoid_spec(tmp_path / "nothere.xml")

    def test_not_xml_is_named(self, tmp_path):
        bad = tmp_path / "bad.xml"
        bad.write_text("<mujoco><worldbody>")
        with pytest.raises(AssetError, match="bad.xml"):
            load_humanoid_spec(bad)

    def test_joint_without_motor_is_named(self, tmp_path):
        text = humanoid_mjcf_path().read_text().replace("<motor name='neck_x'          \tgear='50' \tjoint='neck_x'/>", "")
        assert "neck_x'/>" not in text.split("<actuator>")[1].split("neck_y")[0]
        path = tmp_path / "no_motor.xml"
        path.write_text(text)
        with pytest.raises(AssetError, match="neck_x"):
            load_humanoid_spec(path)

    def test_ball_joint_is_refused(self, tmp_path):
        text = humanoid_mjcf_path().read_text().replace('<joint name="neck_x" axis="1 0 0"', '<joint name="neck_x" type="ball" axis="1 0 0"')
        path = tmp_path / "ball.xml"
        path.write_text(text)
        with pytest.raises(AssetError, match="neck_x.*ball"):
            load_humanoid_spec(path)
