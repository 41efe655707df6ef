"""train_text + evaluate_text_policy end to end on the CPU with stand-in LLC and scorer."""

from __future__ import annotations

import json

import numpy as np

from anyskill.envs import EnvConfig, HLCEnv, HumanoidEnv
from anyskill.learning.train_text import evaluate_text_policy, make_hlc_train_cfg, train_text
from anyskill.render import BatchRenderer, CameraConfig
from anyskill.sim import SimConfig
from tests.anyskill.test_hlc_env import CountingLLC, HeadHeightScorer


def test_two_iterations_then_a_scored_rendered_evaluation(tmp_path):
    base = HumanoidEnv(EnvConfig(sim=SimConfig(num_worlds=4, device="cpu"), reset_mode="default", episode_length=20))
    env = HLCEnv(base, CountingLLC(), HeadHeightScorer(), "stand tall")
    cfg = make_hlc_train_cfg(num_steps_per_env=4, save_interval=1)
    for part in ("actor", "critic"):
        cfg[part]["hidden_dims"] = [16]
    runner = train_text(env, cfg, tmp_path / "run", iterations=2, progress=False)
    assert (tmp_path / "run" / "model_1.pt").is_file()
    renderer = BatchRenderer(base.sim, CameraConfig(width=32, height=32))
    scores = evaluate_text_policy(runner, tmp_path / "out", scorer_name="head-height stand-in", renderer=renderer)
    saved = json.loads((tmp_path / "out" / "scores.json").read_text())
    assert saved == scores and saved["scorer"] == "head-height stand-in"
    assert 0 < saved["similarity_score"] <= 100 and 0 < saved["mean_episode_length_hlc_steps"] <= 4
    states = np.load(tmp_path / "out" / "states.npz")
    assert states["body_pos"].shape[0] == 4 and states["body_pos"].shape[2:] == (15, 3)
    assert states["body_rot"].shape[2:] == (15, 4) and list(states["body_names"])[0] == "pelvis"
    np.testing.assert_allclose(np.linalg.norm(states["body_rot"], axis=-1), 1.0, atol=1e-5)
    for name in ("best_episode.gif", "curves.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
