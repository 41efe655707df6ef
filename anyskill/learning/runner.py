"""Training runs on rsl-rl's ``OnPolicyRunner``: atomic checkpoints, resume, a progress bar.

``train_llc`` builds the humanoid env, the latent wrapper and the runner from plain configs
(``tasks/llc_calm.py``), resumes from the newest checkpoint of the run folder when asked,
and trains. Checkpoints are written to a temporary file and renamed, so a crash never leaves
a truncated ``model_*.pt``; Ctrl-C saves the last finished iteration before it stops; a new run
in a folder that holds an earlier one moves that one aside (:func:`set_aside_previous_run`).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict
from pathlib import Path

import torch

from rsl_rl.runners import OnPolicyRunner

from ..atomic_io import write_json_atomic
from ..paths import REPO_ROOT

__all__ = ["AtomicRunner", "latest_checkpoint", "holds_a_run", "set_aside_previous_run", "slim_checkpoint", "train_llc"]

_NETWORKS = ("actor_state_dict", "critic_state_dict", "encoder_state_dict", "discriminator_state_dict")
_OPTIMIZERS = ("optimizer_state_dict", "calm_optimizer_state_dict")
_SLIM_LOAD = {"actor": True, "critic": True, "calm": True, "optimizer": False, "iteration": True}  # what a slim file holds


class AtomicRunner(OnPolicyRunner):
    """OnPolicyRunner whose checkpoints appear whole or not at all."""

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's save, written to a temporary name and renamed; a logger that uploads models (wandb,
        neptune) is handed the final name."""
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = infos
        tmp = f"{path}.tmp"
        torch.save(saved, tmp)
        os.replace(tmp, path)
        self.logger.save_model(path, self.current_learning_iteration)

    def load(self, path: str, load_cfg: dict | None = None, strict: bool = True, map_location: str | None = None) -> dict:
        """rsl-rl's load; a slim checkpoint (:func:`slim_checkpoint`) loads its networks and iteration, and the
        optimisers start afresh, so a run carried from another machine resumes, exports and evaluates as it is."""
        if load_cfg is None and _is_slim(Path(path)):
            load_cfg = _SLIM_LOAD
        return super().load(path, load_cfg=load_cfg, strict=strict, map_location=map_location)


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The ``model_<iteration>.pt`` with the highest iteration in ``run_dir`` (None if there is none)."""
    found = [(int(m.group(1)), p) for p in Path(run_dir).glob("model_*.pt") if (m := re.fullmatch(r"model_(\d+)\.pt", p.name))]
    return max(found)[1] if found else None


def slim_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """``src`` (a train-llc ``model_N.pt``) without its optimiser states and with its weight matrices in float16:
    about a sixth of the size (21 of 119 MB at the default networks), small enough to carry to another machine
    where ``--resume`` continues the run with the trained critic and discriminator (``--init-from`` an export
    starts both afresh) and new Adam moments. Normalisers and biases stay float32."""
    src, dst = Path(src), Path(dst)
    try:
        saved = torch.load(src, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same one-line error
        raise ValueError(f"{src}: not a readable checkpoint ({e})") from None
    missing = [k for k in (*_NETWORKS, "iter") if not isinstance(saved, dict) or k not in saved]
    if missing:
        raise ValueError(f"{src}: not a train-llc checkpoint (no {', '.join(missing)})")
    for k in _OPTIMIZERS:
        saved.pop(k, None)
    for k in _NETWORKS:
        saved[k] = {n: t.half() if n.endswith("weight") and t.is_floating_point() and t.dim() >= 2 else t
                    for n, t in saved[k].items()}
    saved["slim"] = True
    tmp = Path(f"{dst}.tmp")
    torch.save(saved, tmp)
    os.replace(tmp, dst)
    return dst


def _is_slim(ckpt: Path) -> bool:
    """Whether a checkpoint lacks the optimiser states (:func:`slim_checkpoint`); read without loading the tensors."""
    return "optimizer_state_dict" not in torch.load(ckpt, map_location="cpu", weights_only=False, mmap=True)


def holds_a_run(run_dir: str | Path) -> bool:
    """Whether ``run_dir`` has outputs of a training run: checkpoints, TensorBoard events or a run config."""
    d = Path(run_dir)
    return d.is_dir() and any(any(d.glob(g)) for g in ("model_*.pt", "events.out.tfevents*", "text_run.json", "config.json"))


def set_aside_previous_run(run_dir: str | Path) -> Path | None:
    """Rename a ``run_dir`` that holds a run to ``<run_dir>.prev<k>`` (the first free k) and return the new
    path (None if there was nothing to move): a new run would otherwise mix its logs and checkpoints
    into the earlier run's, and ``--resume`` would pick the wrong newest checkpoint."""
    d = Path(run_dir)
    if not holds_a_run(d):
        return None
    k = 1
    while (moved := d.with_name(f"{d.name}.prev{k}")).exists():
        k += 1
    d.rename(moved)
    return moved


def train_llc(env_cfg, latent_cfg: dict, train_cfg: dict, run_dir: str | Path, *, iterations: int, motion_lib,
              resume: bool = False, progress: bool = True, max_seconds: float | None = None,
              init_from: str | Path | None = None) -> AtomicRunner:
    """Train (or resume) the CALM low-level controller in ``run_dir``; returns the runner.

    ``max_seconds`` stops the run cleanly (checkpoint written, logs flushed) once that much wall
    time has passed, so a long training can be split over calls of limited length with ``resume``.
    ``init_from``: an exported LLC (``export-llc``, e.g. ``models/llc_default.pt``) whose policy and encoder a new
    run starts from (:func:`~.frozen_llc.warm_start_from_export`); not with ``resume``.
    """
    import time

    from .calm import TimeBudgetReached
    from tqdm import tqdm

    from ..envs import HumanoidEnv, LatentEnv

    if resume and init_from is not None:
        raise ValueError("init_from (--init-from) starts a new run: it cannot be combined with resume (--resume)")
    if init_from is not None and not Path(init_from).is_file():
        raise FileNotFoundError(f"--init-from: exported LLC {init_from} does not exist")
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and (run_dir / "config.json").is_file():  # a resumed run keeps the record of where it started
        init_record = json.loads((run_dir / "config.json").read_text()).get("init_from")
    else:
        init_record = None if init_from is None else str(init_from)
    torch.set_float32_matmul_precision("high")  # TF32 matmuls for the [1024, 1024, 512] MLPs on GPUs that have them
    env = LatentEnv(HumanoidEnv(env_cfg, motion_lib=motion_lib), **latent_cfg)
    runner = AtomicRunner(env, train_cfg, log_dir=str(run_dir), device=env.device)
    runner.logger.git_status_repos = [str(REPO_ROOT / "anyskill")]  # record our code's state, not rsl-rl's
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None:
        raise FileNotFoundError(f"--resume: no model_*.pt in {run_dir}")
    if init_from is not None:
        from .frozen_llc import warm_start_from_export

        warm_start_from_export(runner, init_from)
        print(f"policy and encoder from {init_from}; critic and discriminator start fresh")
    if ckpt is not None:
        slim = _is_slim(ckpt)  # for the message: AtomicRunner.load takes either kind
        runner.load(str(ckpt), map_location=env.device)
        runner.current_learning_iteration += 1
        print(f"resumed from {ckpt} (iteration {runner.current_learning_iteration})"
              + ("; a slim checkpoint: the optimisers start afresh" if slim else ""))
    if init_from is not None or ckpt is not None:
        env.reset()  # the latents drawn when CALM attached came from an untrained encoder: draw them from the loaded one
    # the policy warm-up counts the run's first updates, not this call's: a resumed run holds only what is left
    runner.alg.policy_warmup_updates = max(0, runner.alg.policy_warmup_updates - runner.current_learning_iteration)
    if runner.alg.policy_warmup_updates:
        print(f"policy held for {runner.alg.policy_warmup_updates} updates while the critic and discriminator warm up")
    main_rank = runner.gpu_global_rank == 0  # with torchrun, only rank 0 writes configs, logs and checkpoints
    if main_rank:
        config = {"env": _plain(asdict(env_cfg)), "latent": latent_cfg, "train": train_cfg,
                  "motion": motion_lib.motion_options}
        if init_record is not None:
            config["init_from"] = init_record
        write_json_atomic(config, run_dir / "config.json", default=str)
    bar = tqdm(total=iterations, desc="train-llc", unit="it", disable=not (progress and main_rank))
    runner.alg.progress = bar
    runner.alg.deadline = None if max_seconds is None else time.time() + max_seconds
    start_it = runner.current_learning_iteration
    try:
        runner.learn(iterations, init_at_random_ep_len=True)  # a resumed run's env is new too: all in lockstep
    except TimeBudgetReached:  # every rank reaches its deadline at the same iteration boundary
        path = _save_finished(runner, start_it, run_dir)
        if path is not None:
            runner.logger.stop_logging_writer()
            print(f"time budget of {max_seconds:.0f} s reached: saved {path}; continue with --resume")
    except KeyboardInterrupt:
        path = _save_finished(runner, start_it, run_dir)
        print(f"\ninterrupted: {'saved ' + str(path) if path else 'no update finished, nothing saved'}; continue with --resume")
        raise
    finally:
        bar.close()
        if hasattr(runner.logger.writer, "flush"):  # TensorBoard's writer only flushes every 10 s by itself
            runner.logger.writer.flush()
    return runner


def _save_finished(runner, start_it: int, run_dir: Path) -> Path | None:
    """Checkpoint the last update that finished (``start_it`` + the updates of this process - 1), as a
    time-up or Ctrl-C leaves it; None when none finished or this rank does not write."""
    done = runner.alg.updates_done
    if runner.logger.writer is None or done == 0:
        return None
    return save_as_iteration(runner, run_dir, start_it + done - 1)


def save_as_iteration(runner, run_dir: Path, it: int) -> Path:
    """Checkpoint ``runner`` as iteration ``it`` into ``run_dir/model_<it>.pt`` (between rsl-rl's own saves: a
    time-up or a Ctrl-C), so that ``--resume`` continues after it."""
    runner.current_learning_iteration = it
    path = Path(run_dir) / f"model_{it}.pt"
    runner.save(str(path))
    return path


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, torch.Tensor):
        return value.tolist()
    return value.value if hasattr(value, "value") else value
