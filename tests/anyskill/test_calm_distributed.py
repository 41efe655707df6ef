"""Two CPU ranks (gloo) run one CALM update on different data; E's and D's weights stay identical."""

from __future__ import annotations

import socket

import pytest
import torch
import torch.multiprocessing as mp


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank(rank: int, world_size: int, port: int, out: str) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    import warp as wp

    wp.config.quiet = True
    torch.set_num_threads(1)
    torch.distributed.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world_size)
    from anyskill.envs import HumanoidEnv, LatentEnv
    from anyskill.learning import CALM
    from anyskill.motion import MotionLib
    from anyskill.tasks.llc_calm import make_config

    torch.manual_seed(100 + rank)  # different initial weights and data on each rank
    env_cfg, latent_cfg, cfg = make_config(num_envs=2, device="cpu", seed=rank)
    cfg["num_steps_per_env"] = 4
    for part in ("actor", "critic"):
        cfg[part]["hidden_dims"] = [16]
    cfg["algorithm"].update(encoder_hidden_dims=[16], discriminator_hidden_dims=[16], discriminator_batch_size=8,
                            discriminator_updates=2, policy_window_buffer=16, encoder_window=8)
    cfg["multi_gpu"] = {"global_rank": rank, "local_rank": rank, "world_size": world_size}
    motions = MotionLib(device="cpu", clips=["h_amp_humanoid_walk.npz", "h_t_Mma_Kick.npz"])
    env = LatentEnv(HumanoidEnv(env_cfg, motion_lib=motions), **latent_cfg)
    alg = CALM.construct_algorithm(env.get_observations(), env, cfg, "cpu")
    alg.broadcast_parameters()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(cfg["num_steps_per_env"]):
            obs, rew, dones, extras = env.step(alg.act(obs))
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    alg.update()
    flat = torch.cat([p.detach().flatten() for p in alg._calm_parameters()])
    torch.save({"calm": flat, "actor": torch.cat([p.detach().flatten() for p in alg.actor.parameters()])}, f"{out}/rank{rank}.pt")
    torch.distributed.destroy_process_group()


def test_two_gloo_ranks_keep_encoder_and_discriminator_in_sync(tmp_path):
    if not torch.distributed.is_available() or not torch.distributed.is_gloo_available():
        pytest.skip("torch.distributed with gloo is not available")
    mp.spawn(_rank, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    assert r0["calm"].numel() > 0
    torch.testing.assert_close(r0["calm"], r1["calm"], rtol=0, atol=0)
    torch.testing.assert_close(r0["actor"], r1["actor"], rtol=0, atol=0)
