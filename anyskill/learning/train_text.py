"""One instruction -> a trained high-level policy, with its outputs in a run folder.

``train_text`` trains plain rsl-rl PPO on ``HLCEnv`` (frozen LLC, text reward), then
``evaluate_text_policy`` runs the deterministic policy for one episode in every world and
writes:

- ``scores.json``: the similarity score (100 x cosine of the agent's features and the text's,
  per frame, as the paper's tables; the scorer is named), episode lengths, fall rate;
- ``states.npz``: per-frame body positions and rotations (xyzw) of the evaluation episodes,
  canonical body order, (worlds, frames, bodies, 3 / 4), plus per-HLC-step similarity; a world's
  first ``num_frames`` frames are its episode (the start, then the state after each LLC step up to
  the one in which it fell or timed out, which had reset it); later ones belong to the next episode;
- ``best_episode.gif``: the world with the highest score when the steps after a fall count as 0
  (``best_world`` in scores.json), rendered from the training camera, and ``best_upright_episode.gif``
  when that world spent time down (:func:`gif_worlds`); ``curves.png``: reward and
  similarity curves; the checkpoints and logs.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from ..atomic_io import temporary_beside, write_json_atomic

if TYPE_CHECKING:
    from ..envs import HLCConfig

__all__ = ["DEFAULT_LLC", "START_MODES", "INIT_MODES", "build_text_env", "hlc_config", "make_hlc_train_cfg",
           "scale_actor_mean_init", "init_actor_at_latent", "screen_clip_latents", "SCREEN_HLC_STEPS", "choose_initial_latent", "default_projection_warmup",
           "train_text", "run_text_episode", "text_baselines", "evaluate_text_policy"]

DEFAULT_LLC = "models/llc_default.pt"
"""The exported LLC that train-text loads by default, relative to the checkout."""


START_MODES = ("reference", "rest")
"""Where HLC episodes start: ``reference``, a motion-library frame (clip by category weight, time
uniform; the LLC's own training starts) moved to the world origin, the clip's heading kept; ``rest``,
the asset's zero pose at rest, which the shipped LLC never saw in training: from it, it falls
within ~1.5 s under 98% of the clip latents (README)."""


def build_text_env(text: str, *, llc: str | None, scorer_kind: str, clip_checkpoint: str | None, reward: str,
                    early_termination: bool, num_envs: int | None, device: str | None, start: str = "reference",
                    hlc: dict | None = None, scene: str | None = None, fall_head_height: float | None = None,
                    compile_scorer: bool = False):
    """(HLCEnv, renderer, scorer name, LLC path) for one instruction: the frozen LLC (default
    ``models/llc_default.pt``), a humanoid env whose episodes start as ``start`` says (:data:`START_MODES`),
    the renderer, the scorer and the reward; ``hlc`` sets :class:`HLCConfig` fields (``w_text``,
    ``w_latent``, ``alive_bonus``, ...; None values keep the defaults). ``scene``: a shipped scene's
    name or a scene USD (:func:`anyskill.scene.load_scene`): its object joins every world, the camera
    aims at it, the HLC observes it and the offline scorer gets its object phrases. ``fall_head_height``: a
    world whose head is lower has fallen and is reset (default ``FALL_HEAD_HEIGHT``, 0.15 m, the paper's rule).
    ``compile_scorer``: run the scorer through ``torch.compile`` (:meth:`OfflineScorer.compile`, :meth:`ClipScorer.compile`)."""
    import warp as wp

    from ..envs import FALL_HEAD_HEIGHT, EnvConfig, HLCEnv, HumanoidEnv
    from ..paths import REPO_ROOT
    from ..render import BatchRenderer
    from ..rewards.select import build_scorer
    from ..rewards.variants import ground_posecodes, make_text_reward
    from ..scene import SceneObject, load_scene
    from ..sim import SimConfig, resolve_device
    from .frozen_llc import FrozenLLC

    if start not in START_MODES:
        raise ValueError(f"start must be one of {START_MODES}, got {start!r}")
    if fall_head_height is None:
        fall_head_height = FALL_HEAD_HEIGHT
    if not 0.0 <= fall_head_height < 2.0:
        raise ValueError(f"fall_head_height (--fall-head-height) must be in [0, 2) m, got {fall_head_height}")
    scene_spec = load_scene(scene) if scene else None
    cfg = hlc_config(early_termination=early_termination, **(hlc or {}))
    text = text.strip()
    if not text:
        raise ValueError('TEXT is empty: say what the humanoid should do, e.g. TEXT="raise both arms"')
    device = resolve_device(device)
    llc_path = Path(llc) if llc else REPO_ROOT / DEFAULT_LLC
    if not llc_path.is_file():
        raise FileNotFoundError(f"no LLC at {llc_path}: train one (make train-llc) and export it "
                                f"(anyskill export-llc runs/llc/model_N.pt --out {DEFAULT_LLC}), or pass --llc")
    frozen = FrozenLLC(llc_path, device=str(wp.device_to_torch(device)))
    n = num_envs or (1024 if device.startswith("cuda") else 16)  # CPU: 16 learn faster per minute than 4
    sim_cfg = SimConfig(num_worlds=n, device=device, scene_paths=(str(scene_spec.path),) if scene_spec else ())
    if start == "rest":
        base = HumanoidEnv(EnvConfig(sim=sim_cfg, reset_mode="default", min_body_height={"head": fall_head_height}))
    else:
        from ..motion import MotionLib

        motion = MotionLib(device=str(wp.device_to_torch(device)), **frozen.motion_options)  # its starts
        base = HumanoidEnv(EnvConfig(sim=sim_cfg, reset_mode="reference", reference_centered=True,
                                     min_body_height={"head": fall_head_height}), motion_lib=motion)  # fmt: skip
    obj = SceneObject(base.sim, scene_spec) if scene_spec else None
    renderer = BatchRenderer(base.sim, scene_spec.camera() if scene_spec else None)
    scorer, scorer_name = build_scorer(scorer_kind, renderer=renderer, device=str(wp.device_to_torch(device)),
                                       clip_checkpoint=clip_checkpoint, scene_object=obj)
    if compile_scorer:
        if not hasattr(scorer, "compile"):
            raise ValueError(f"--compile-scorer compiles the offline scorer or CLIP; this run scores with {scorer_name}")
        scorer.compile()
    reward_kwargs = {"baseline": scorer.text_features(["a humanoid"])[0]} if reward == "projection" else {}
    if reward == "ground_prior":
        reward_kwargs = {"ground": ground_posecodes(scorer)}
    env = HLCEnv(base, frozen, scorer, text, cfg, text_reward=make_text_reward(reward, **reward_kwargs), scene_object=obj)
    return env, renderer, scorer_name, llc_path


def hlc_config(**settings) -> HLCConfig:
    """:class:`HLCConfig` with ``settings`` (None values skipped); an unknown name is refused by name."""
    from dataclasses import fields

    from ..envs import HLCConfig

    known = {f.name for f in fields(HLCConfig)}
    unknown = sorted(set(settings) - known)
    if unknown:
        raise ValueError(f"unknown HLC setting(s) {unknown}; known: {sorted(known)}")
    return HLCConfig(**{k: v for k, v in settings.items() if v is not None})


def make_hlc_train_cfg(*, num_steps_per_env: int = 16, save_interval: int = 100) -> dict:
    """rsl-rl runner config for the HLC: PPO, actor/critic MLPs [1024, 512] (the paper's)."""
    hidden = [1024, 512]
    return {
        "num_steps_per_env": num_steps_per_env,
        "save_interval": save_interval,
        # the actor's output layer is scaled by this at init (ours; read by train_text, not rsl-rl):
        # as ASE's HLC (mean ~ uniform(-0.01, 0.01), fixed std), the first latents
        # z = normalize(mean + noise) are spread over the sphere instead of around one direction
        "actor_mean_init_scale": 0.01,
        # with an initial latent (INIT_MODES' best-clip), the output bias is this times that unit latent
        "actor_init_latent_norm": 1.0,
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "logger": "tensorboard",
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 5, "num_mini_batches": 4, "clip_param": 0.2,
                      "gamma": 0.99, "lam": 0.95, "value_loss_coef": 1.0, "entropy_coef": 0.0, "learning_rate": 3e-4,
                      # a fixed rate: the adaptive schedule (KL target 0.01) cut the rate to its 1e-5
                      # floor in the first iteration and kept it there (KL over 64 dims of a small std)
                      "max_grad_norm": 1.0, "schedule": "fixed", "desired_kl": 0.01},
        "actor": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "relu", "obs_normalization": True,
                  # a fixed std of 0.1 (ASE's HLC: exp(-2.3)); with the mean near 0 at init, exploration
                  # starts over the whole sphere and narrows as the mean grows
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": 0.1, "learn_std": False}},
        "critic": {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "relu", "obs_normalization": True},
    }


def _actor_output_layer(runner) -> torch.nn.Linear:
    """The last linear layer of the actor's MLP: its output is the action mean."""
    return [m for m in runner.alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]


@torch.no_grad()
def scale_actor_mean_init(runner, scale: float) -> None:
    """Multiply the actor's output layer (weights and bias) by ``scale``: 1 leaves rsl-rl's init."""
    if scale != 1.0:
        last = _actor_output_layer(runner)
        last.weight.mul_(scale)
        last.bias.mul_(scale)


INIT_MODES = ("spread", "best-clip")
"""How the HLC's mean latent starts: ``spread``, near 0 so the first latents cover the sphere (ASE's
HLC, the paper's); ``best-clip``, at the clip latent that :func:`screen_clip_latents` scores highest
for the text (ours), so PPO refines the library's closest skill instead of searching for it."""


@torch.no_grad()
def init_actor_at_latent(runner, z: torch.Tensor, norm: float = 1.0) -> None:
    """Set the actor's output bias to ``norm * z`` (z unit): with the output weights scaled down
    (:func:`scale_actor_mean_init`) every world's mean latent starts at z, and the action noise
    (std 0.1 per dim, norm ~0.8 over 64 dims) explores around it."""
    last = _actor_output_layer(runner)
    if z.shape != last.bias.shape:
        raise ValueError(f"initial latent has shape {tuple(z.shape)}, the actor outputs {tuple(last.bias.shape)}")
    last.bias.copy_(norm * torch.nn.functional.normalize(z.float(), dim=-1).to(last.bias.device))


def _clip_first_latents(env) -> tuple[torch.Tensor, torch.Tensor]:
    """(clip ids (K,), index into ``env.llc_latents`` of each clip's first latent (K,))."""
    clip_ids = env.llc.latent_clip.to(env.device)
    clips = torch.unique(clip_ids)
    return clips, torch.stack([torch.nonzero(clip_ids == c)[0, 0] for c in clips])


def _hold_latents(env, latent_index: torch.Tensor, steps: int | None = None, progress: str | None = None,
                  starts: int = 0) -> dict:  # fmt: skip
    """Slot i holds ``env.llc_latents[latent_index[i]]`` for a whole episode (:func:`run_text_episode`,
    ``steps`` long, from the start family ``starts``), in batches of the env's worlds (a batch's spare worlds repeat its first latent
    and are dropped); returns each slot's ``score``, ``score_falls_as_zero``, ``lengths`` and ``fell``.
    ``progress``: a progress bar over the batches with that title."""
    from tqdm import tqdm

    n, keys = env.num_envs, ("score", "score_falls_as_zero", "lengths", "fell")
    parts = {key: [] for key in keys}
    for lo in tqdm(range(0, len(latent_index), n), desc=progress, unit="batch", disable=progress is None):
        idx = latent_index[lo : lo + n]
        z = env.llc_latents[torch.cat([idx, idx[:1].expand(n - len(idx))])]
        ep = run_text_episode(env, lambda obs, step: z, steps=steps, starts=starts)
        for key in keys:
            parts[key].append(ep[key][: len(idx)])
    return {key: torch.cat(v) for key, v in parts.items()}


SCREENING_STARTS = 200_000
"""Reset-RNG offset of the starts :func:`screen_clip_latents` scores the clip latents on (neither the
reported scores' starts, offset 0, nor the selection's)."""


SCREENING_PASS_STRIDE = 1000
"""Reset-RNG offset between the families of starts of a screening's passes (every batch of a pass restarts its
family, and a world is reset once per batch, more often only after falls, so families this far apart share no start)."""


SCREEN_HLC_STEPS = 20
"""HLC steps (3.3 s at 6 Hz) each clip latent is held for in the ``best-clip`` screening."""


@torch.no_grad()
def screen_clip_latents(env, hlc_steps: int = SCREEN_HLC_STEPS, progress: bool = True, min_starts: int = 1) -> dict:
    """Score every clip's first LLC latent for the env's text: world w holds clip w mod K's latent
    for ``hlc_steps`` HLC steps (several starts per clip when there are more worlds than clips;
    batches of worlds when fewer); a clip's score is its worlds' mean of 100 x similarity with the
    steps after a fall as 0, so a latent that falls cannot win. Each clip gets at least ``min_starts``
    starts, more when the worlds hold more (one start's score is noisy: a clip's luck on it can rank it
    first, or leave a better one out of the top ten), in passes over the worlds when they hold fewer,
    each pass from its own family of starts. The starts are :data:`SCREENING_STARTS` on: the screened
    latent can be the policy a run keeps, so it is not picked on the starts its reported score is
    measured on. The env is reset afterwards.

    Returns ``best_latent`` (D,), ``best_clip`` (name), ``best_score``, ``hlc_steps``,
    ``starts_per_clip`` and ``top`` (the five best clips with their scores)."""
    if min_starts < 1:
        raise ValueError(f"min_starts must be >= 1, got {min_starts}")
    clips, firsts = _clip_first_latents(env)
    k = len(firsts)
    fit = max(1, env.num_envs // k)  # starts per clip that one pass over the worlds holds
    reps = max(min_starts, fit)
    num_passes, passes = -(-reps // fit), []
    for j in range(num_passes):  # a pass per family of starts: world w starts alike in every batch of one family,
        g = min(fit, reps - j * fit)  # so a clip's starts in one pass could land on one world and repeat
        title = f"screening {k} clip latents" + (f", pass {j + 1} of {num_passes}" if num_passes > 1 else "")
        held = _hold_latents(env, firsts.repeat(g), steps=hlc_steps,  # slot r * k + c: clip c, its start r
                             starts=SCREENING_STARTS + j * SCREENING_PASS_STRIDE, progress=title if progress else None)
        passes.append(held["score_falls_as_zero"].view(g, k))
    scores = torch.cat(passes).mean(0)
    env.reset()
    names = getattr(env.llc, "clip_names", None)
    name = lambda i: names[int(clips[i])] if names else int(clips[i])  # noqa: E731
    ranked = torch.argsort(scores, descending=True)
    best = int(ranked[0])
    return {"best_latent": env.llc_latents[firsts[best]].clone(), "best_clip": name(best),
            "best_score": round(float(scores[best]), 3), "hlc_steps": hlc_steps, "starts_per_clip": reps,
            "top": [{"clip": name(int(i)), "score": round(float(scores[i]), 3)} for i in ranked[:5]]}


def choose_initial_latent(env, init: str, screen_steps: int = SCREEN_HLC_STEPS,
                          screen_starts: int = 1) -> tuple[torch.Tensor | None, dict | None]:
    """(initial latent or None, the screening's record with its ``seconds`` or None) for ``init``
    (:data:`INIT_MODES`); ``screen_steps`` and ``screen_starts``: the screening's HLC steps per clip and
    its least number of starts per clip (:func:`screen_clip_latents`)."""
    import time

    if init not in INIT_MODES:
        raise ValueError(f"init must be one of {INIT_MODES}, got {init!r}")
    if screen_steps < 1:
        raise ValueError(f"screen_steps must be >= 1, got {screen_steps}")
    if screen_starts < 1:
        raise ValueError(f"screen_starts must be >= 1, got {screen_starts}")
    if init == "spread":
        return None, None
    start = time.time()
    screening = screen_clip_latents(env, hlc_steps=screen_steps, min_starts=screen_starts)
    screening["seconds"] = round(time.time() - start, 1)
    return screening.pop("best_latent"), screening


def default_projection_warmup(iterations: int) -> int:
    """Iterations scored with the real scorer before the state projection takes over: a fifth."""
    return max(1, iterations // 5)


SELECTION_STARTS = 100_000
"""Reset-RNG offset of the starts on which ``train_text`` picks the policy it keeps: not the starts of
the reported scores (offset 0), so those do not measure the very thing the pick maximised."""


def _restart_episode_sums(runner) -> None:
    """After every world was reset outside rsl-rl's rollout: its logger's running episode sums start over
    (else the episodes cut by the reset are logged joined to the next ones)."""
    log = runner.logger
    for name in ("cur_reward_sum", "cur_episode_length", "cur_ereward_sum", "cur_ireward_sum"):
        if isinstance(getattr(log, name, None), torch.Tensor):
            getattr(log, name).zero_()


class PolicySelection:
    """Keeps the actor that scores best with the steps after a fall as 0 (a deterministic episode from
    :data:`SELECTION_STARTS`) among the initial policy and every ``every``-th iteration's.

    With 16 worlds (a CPU run) the PPO updates are noisy: the policy's score moves by several points
    from one checkpoint to the next and can end below where it started (the screened clip latent)."""

    def __init__(self, every: int, scorer):
        self.every, self.scorer = every, scorer
        self.history: list[dict] = []
        self.best_score: float | None = None
        self.best_iteration: int | None = None
        self.best_actor: dict | None = None
        self.unlogged: list[tuple[int, float]] = []  # (iteration, score) not yet in TensorBoard

    @torch.no_grad()
    def __call__(self, runner, hlc_env, iteration: int, run_dir: Path) -> None:
        import copy

        base, current = hlc_env.env, hlc_env.scorer
        position = base.reset_sampling_position()
        hlc_env.scorer = self.scorer  # the real scorer, also while training runs on the projection
        try:
            policy = runner.get_inference_policy(device=hlc_env.device)
            ep = run_text_episode(hlc_env, lambda obs, step: policy(obs), starts=SELECTION_STARTS)
        finally:
            hlc_env.scorer = current
            base.restart_reset_sampling(position)  # training's starts go on as if nothing happened
            hlc_env.reset()
            _restart_episode_sums(runner)
        score = float(ep["score_falls_as_zero"].mean())
        self.history.append({"iteration": iteration, "score_falls_as_zero": round(score, 3),
                             "fall_rate": float(ep["fell"].float().mean()),
                             "down_rate": float(ep["ended_down"].float().mean())})
        self.unlogged.append((iteration, score))
        self.log(runner.logger.writer)
        if self.best_score is None or score > self.best_score:
            self.best_score, self.best_iteration = score, iteration
            self.best_actor = copy.deepcopy(runner.alg.save()["actor_state_dict"])
            runner.save(str(run_dir / "model_best.pt"), infos={"selection": self.history[-1]})
        write_json_atomic(self.as_dict(), run_dir / "selection.json")  # kept up to date: a resumed run reads it

    def log(self, writer) -> None:
        """Write the scores TensorBoard has not had yet: the start's is scored before rsl-rl's first ``learn``
        opens the writer (``writer`` None until then)."""
        if writer is None:
            return
        for iteration, score in self.unlogged:
            writer.add_scalar("Selection/score_falls_as_zero", score, iteration)
        self.unlogged.clear()

    def restore(self, run_dir: Path, done: int) -> None:
        """Take up an interrupted run's selection: its history up to ``done`` iterations (``selection.json``)
        and its best actor (``model_best.pt``)."""
        path, best = run_dir / "selection.json", run_dir / "model_best.pt"
        if not path.is_file() or not best.is_file():
            return
        saved = torch.load(best, weights_only=False, map_location="cpu")
        mark = (saved.get("infos") or {}).get("selection", {})
        self.history = [h for h in json.loads(path.read_text())["history"] if h["iteration"] <= done]
        if mark.get("iteration") is not None and mark["iteration"] <= done:
            self.best_score, self.best_iteration = float(mark["score_falls_as_zero"]), int(mark["iteration"])
            self.best_actor = saved["actor_state_dict"]

    def keep_best(self, runner) -> None:
        """Put the best actor back into ``runner`` (what evaluation and inference then use)."""
        if self.best_actor is not None:
            runner.alg.load({"actor_state_dict": self.best_actor}, {"actor": True}, strict=True)

    def as_dict(self) -> dict:
        return {"every": self.every, "starts": SELECTION_STARTS, "kept_iteration": self.best_iteration,
                "kept_score_falls_as_zero": None if self.best_score is None else round(self.best_score, 3),
                "history": self.history}


class _ChunkedLearn:
    """``runner.learn`` in pieces that end at the selection's iterations. rsl-rl saves a checkpoint at the
    end of every ``learn``; of those off ``save_interval`` only the newest is kept, to resume from."""

    def __init__(self, runner, hlc_env, run_dir: Path, iterations: int, selection: PolicySelection | None, done: int = 0):
        self.runner, self.hlc_env, self.run_dir, self.total, self.selection = runner, hlc_env, run_dir, iterations, selection
        self.done = done  # iterations finished (a resumed run starts with its checkpoint's)
        self.extra: Path | None = None  # the newest piece's checkpoint off save_interval, kept for --resume
        self.lockstep = True  # every world was just reset (a new env, or a selection)

    def __call__(self, n: int) -> None:
        while n > 0:
            k = n if self.selection is None else min(n, self.selection.every - self.done % self.selection.every)
            if self.done:
                self.runner.current_learning_iteration += 1
            # worlds in lockstep would all time out in the same rollout step: spread their episode lengths
            self.runner.learn(k, init_at_random_ep_len=self.lockstep)
            if self.runner.logger.writer is not None:  # rsl-rl opens a new writer, a new event file, in every learn()
                self.runner.logger.init_logging_writer = lambda: None  # keep the first for the pieces after
                if self.selection is not None:
                    self.selection.log(self.runner.logger.writer)  # the start's score, taken before the writer
            self.lockstep = False
            self.done += k
            n -= k
            self.keep_newest(self.runner.current_learning_iteration)  # rsl-rl saved it
            if self.selection is not None and self.done % self.selection.every == 0:
                self.selection(self.runner, self.hlc_env, self.done, self.run_dir)
                self.lockstep = True

    def keep_newest(self, it: int) -> None:
        """``model_<it>.pt`` was just saved: drop the previous checkpoint off ``save_interval`` (one is
        enough to resume)."""
        path = self.run_dir / f"model_{it}.pt"
        if self.extra is not None and self.extra != path:
            self.extra.unlink(missing_ok=True)
        self.extra = path if it % self.runner.cfg["save_interval"] else None

    def save(self, it: int) -> Path:
        """Checkpoint the runner as iteration ``it`` (a time-up or Ctrl-C between rsl-rl's own saves)."""
        from .runner import save_as_iteration

        path = save_as_iteration(self.runner, self.run_dir, it)
        self.keep_newest(it)
        return path


class _TimeUp(Exception):
    """Raised after the PPO update in which ``max_seconds`` ran out."""


def train_text(hlc_env, train_cfg: dict, run_dir: str | Path, *, iterations: int, progress: bool = True,
               projection_warmup: int | None = None, projection_check_every: int = 10, projection_refit_every: int = 10,
               max_seconds: float | None = None, init_latent: torch.Tensor | None = None, select_every: int = 0,
               resume: bool = False, verbose: bool = False):
    """Train PPO on ``hlc_env`` into ``run_dir`` (atomic checkpoints, TensorBoard); returns the runner,
    whose ``text_history`` lists (seconds, iteration, mean similarity) after every update.

    ``max_seconds`` ends training after the update in which that much wall time has passed
    (a checkpoint of that iteration is written), so a run fits a fixed budget.

    With ``projection_warmup`` = k, the first k iterations score with the real scorer while
    collecting (state, feature) pairs, a state-projection MLP is fitted on them
    (``projection.pt``, ``projection.json`` in ``run_dir``), and the remaining iterations score
    with it, calling the real scorer every ``projection_check_every`` steps to log the drift; every
    ``projection_refit_every`` iterations (0: never) the MLP is refitted on the warm-up pairs and the
    real features of those checks, so it follows the states the policy moves to.
    The env's real scorer is put back at the end, so evaluation measures the same way.
    ``init_latent`` (D,): the actor's mean latent starts there (:func:`init_actor_at_latent`, norm
    ``train_cfg["actor_init_latent_norm"]``) instead of near 0.
    ``select_every`` > 0: the initial policy, every ``select_every``-th iteration's and the last are
    scored (:class:`PolicySelection`), the best is saved as ``model_best.pt`` and is the runner's policy
    on return (``runner.selection`` has the record); 0 keeps the last.
    ``resume``: continue from the newest ``model_<i>.pt`` in ``run_dir`` (weights, optimiser and
    normaliser state, iteration count; the selection's history and best actor) up to ``iterations`` in
    all; ``init_latent`` is then ignored. Not for projection runs (their training pairs are not saved).
    Ctrl-C saves the last finished iteration as ``model_<i>.pt`` (and ``selection.json``) and re-raises.
    With ``progress`` the progress bar shows the mean similarity and rsl-rl's per-iteration console block is
    left out (TensorBoard still gets every number); ``verbose`` prints it too.
    """
    import contextlib
    import io
    import time

    from tqdm import tqdm

    from ..paths import REPO_ROOT
    from .runner import AtomicRunner, latest_checkpoint

    deadline = None if max_seconds is None else time.time() + max_seconds
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and projection_warmup:
        raise ValueError(f"--resume cannot continue a --projection run ({run_dir}): the projection's training "
                         "pairs are not saved; start it again")
    runner = AtomicRunner(hlc_env, train_cfg, log_dir=str(run_dir), device=hlc_env.device)
    done = 0  # iterations finished before this call
    ckpt = latest_checkpoint(run_dir) if resume else None
    if resume and ckpt is None:
        raise FileNotFoundError(f"--resume: no model_<i>.pt in {run_dir} to continue from")
    if ckpt is not None:
        runner.load(str(ckpt), map_location=hlc_env.device)
        done = runner.current_learning_iteration + 1
        print(f"resumed from {ckpt}: {done} of {iterations} iterations done")
    else:
        scale_actor_mean_init(runner, train_cfg.get("actor_mean_init_scale", 1.0))
        if init_latent is not None:
            init_actor_at_latent(runner, init_latent, train_cfg.get("actor_init_latent_norm", 1.0))
    runner.logger.git_status_repos = [str(REPO_ROOT / "anyskill")]
    bar = tqdm(total=iterations, initial=min(done, iterations), desc=f"train-text {hlc_env.text[:30]!r}", unit="it",
               disable=not progress)
    update = runner.alg.update

    runner.text_history = []  # (seconds since start, iteration, mean similarity of the worlds) after every update
    start = time.time()

    def update_with_progress():
        out = update()
        bar.update(1)
        runner.text_history.append((time.time() - start, done + len(runner.text_history), float(hlc_env.similarity.mean())))
        return out

    def log_then_check_time(*args, **kwargs):  # the iteration is logged before a time-up ends the run
        # rsl-rl prints ~20 lines per iteration, which break the progress bar: TensorBoard has them
        with contextlib.redirect_stdout(io.StringIO()) if progress and not verbose else contextlib.nullcontext():
            log(*args, **kwargs)
        if progress:
            bar.set_postfix(similarity=f"{float(hlc_env.similarity.mean()):.3f}", refresh=False)
        if deadline is not None and time.time() > deadline:
            raise _TimeUp

    runner.alg.update = update_with_progress
    log = runner.logger.log
    runner.logger.log = log_then_check_time
    real_scorer = hlc_env.scorer
    selection = PolicySelection(select_every, real_scorer) if select_every > 0 else None
    runner.selection = selection
    learn = _ChunkedLearn(runner, hlc_env, run_dir, iterations, selection, done=done)
    if ckpt is not None:
        learn.keep_newest(done - 1)
        if selection is not None:
            selection.restore(run_dir, done)
    try:
        if selection is not None and not selection.history:
            selection(runner, hlc_env, done, run_dir)  # the start (with --init best-clip, the screened latent)
        _learn_phases(runner, hlc_env, learn, iterations - done, projection_warmup, projection_check_every,
                      projection_refit_every)
        if selection is not None and selection.history[-1]["iteration"] != max(iterations, done):
            selection(runner, hlc_env, max(iterations, done), run_dir)  # the last policy competes too
    except _TimeUp:
        it = runner.current_learning_iteration
        path = learn.save(it)
        print(f"time budget of {max_seconds:.0f} s reached after iteration {it}: saved {path} (--resume continues it)")
        if selection is not None and selection.history[-1]["iteration"] != it + 1:
            selection(runner, hlc_env, it + 1, run_dir)
    except KeyboardInterrupt:
        finished = done + len(runner.text_history)  # updates that ran to the end (a piece may have begun the next)
        if finished > done:
            learn.save(finished - 1)
        newest = latest_checkpoint(run_dir)
        print(f"\ninterrupted after {finished} iterations: " + (f"{newest} holds them; --resume continues the run"
                                                               if newest else "no checkpoint yet"))
        raise
    finally:
        bar.close()
        if hasattr(runner.logger.writer, "flush"):  # TensorBoard's writer only flushes every 10 s by itself
            runner.logger.writer.flush()
        runner.alg.update = update
        runner.logger.log = log
        hlc_env.scorer = real_scorer
    if selection is not None:
        selection.keep_best(runner)  # selection.json is written at every scoring
    return runner


def _learn_phases(runner, hlc_env, learn: _ChunkedLearn, iterations: int, projection_warmup, projection_check_every,
                  projection_refit_every: int = 10) -> None:
    """``iterations`` more of plain training, or a warm-up with the real scorer, the projection fit, and
    training on it (refitted every ``projection_refit_every`` iterations on the drift checks' real
    features; 0: never); ``learn``'s selection scores the policy every ``selection.every`` iterations."""
    run_dir = learn.run_dir
    if not projection_warmup:
        if iterations > 0:
            learn(iterations)
        return
    from ..rewards.state_projection import CollectingScorer, ProjectionScorer, fit_state_projection

    real_scorer = hlc_env.scorer
    warm = min(projection_warmup, iterations)
    # the projection reads what the policy sees: the HLC's observation (with a scene, the object's too)
    inputs = lambda env: hlc_env.get_observations()["policy"]  # noqa: E731
    collector = CollectingScorer(real_scorer, inputs=inputs)
    hlc_env.scorer = collector
    learn(warm)
    model, stats = fit_state_projection(*collector.pairs())
    fits = [{"iteration": runner.current_learning_iteration, **stats}]
    print(f"state projection fitted on {stats['pairs']} pairs: validation cosine {stats['val_cosine']:.3f}")
    proj = ProjectionScorer(model, real_scorer, check_every=projection_check_every, inputs=inputs,
                            collector=collector if projection_refit_every and projection_check_every else None)
    hlc_env.scorer = proj

    def save():
        tmp = run_dir / "projection.pt.tmp"  # whole or not at all, like every file of the run
        torch.save({k: v.cpu() for k, v in proj.projection.state_dict().items()}, tmp)
        os.replace(tmp, run_dir / "projection.pt")
        write_json_atomic({**fits[-1], "fits": fits}, run_dir / "projection.json")

    save()
    done = warm
    while done < iterations:
        chunk = min(projection_refit_every or iterations, iterations - done)
        learn(chunk)
        done += chunk
        if proj.collector is not None and done < iterations:  # refit on the warm-up and every drift check so far
            proj.projection, stats = fit_state_projection(*collector.pairs(), init=proj.projection, epochs=5)
            fits.append({"iteration": runner.current_learning_iteration, **stats})
            save()


@torch.no_grad()
def run_text_episode(env, act, *, record: bool = False, similarity_termination: bool = False,
                     steps: int | None = None, starts: int = 0) -> dict:
    """One episode in every world of an ``HLCEnv``: ``act(obs, step) -> latents (N, D)``. World w
    starts from the same state in every call (the env's first reset draws after construction).

    The episode runs its full length (300 LLC steps by default) and ends early only on a fall:
    the similarity-drop rule is a training device, and scoring with it on would cut a policy's
    episode as soon as it drifts from the text, hiding what it does next
    (``similarity_termination=True`` keeps the env's rule, for comparison). ``steps`` cuts every
    episode at that many HLC steps (the "full length" below is then ``steps``). ``starts``: which
    fixed family of start states (0: the one every reported score uses; see :data:`SELECTION_STARTS`).

    Returns per-world ``score`` (100 x mean cosine to the text over the episode's HLC steps, the
    start included; not the step a world finished in, a fall or the time-out, whose state is already
    the next episode's start), ``score_falls_as_zero`` (the same sum over the full length: the steps after
    a fall count as 0, so falling early cannot raise it), ``lengths`` (HLC steps), ``num_frames`` (of
    ``frames``, those of the episode), ``fell`` (bool), ``similarity`` (N, steps + 1), ``score_down_as_zero``
    (as ``score_falls_as_zero``, the steps spent down counted as 0 too: comparable between runs trained
    with different fall rules, and for upright skills the number that lying down cannot raise), ``time_down``
    (the share of the full length's HLC steps the world was *down*, head under
    :data:`~anyskill.envs.DOWN_HEAD_HEIGHT`, or fallen), ``ended_down`` (bool: fell, or down over each
    of the last :data:`ENDED_DOWN_STEPS` HLC steps) and, with ``record``, ``frames`` (N, LLC steps + 1, bodies, 7).
    """
    rule = env.cfg_hlc.early_termination
    env.cfg_hlc.early_termination = rule and similarity_termination
    try:
        return _run_text_episode(env, act, record, steps, starts)
    finally:
        env.cfg_hlc.early_termination = rule


ENDED_DOWN_STEPS = 6
"""HLC steps (1 s) a world must stay down at the end of an episode to count as ``ended_down``."""


def _run_text_episode(env, act, record: bool, steps: int | None = None, starts: int = 0) -> dict:
    env.env.restart_reset_sampling(starts)  # every policy scored from the same starts
    obs = env.reset()
    env.recorder = [env.body_poses()] if record else None
    sims, alive = [env.similarity.clone()], torch.ones(env.num_envs, dtype=torch.bool, device=env.device)
    lengths = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
    num_frames = torch.ones_like(lengths)  # recorded frames of the episode: the start, then each LLC step's
    fell = torch.zeros_like(alive)
    down = env.env.down_t
    downs = []  # (N,) per HLC step: down or fallen; a world that timed out keeps its last state's
    length = int(env.max_episode_length) if steps is None else min(int(steps), int(env.max_episode_length))
    for step in range(length):
        obs, _, done, extras = env.step(act(obs, step))
        sims.append(env.similarity.clone())
        lengths += alive.long()
        num_frames += alive.long() * extras["llc_steps_in_episode"]
        fell |= extras["fell"] & alive  # during any of the step's LLC steps
        down = torch.where(alive & ~done, env.env.down_t, down) | fell
        downs.append(down.clone())
        alive &= ~done
        if not alive.any():
            break
    downs += [fell.clone()] * (length - len(downs))  # every world finished early: the rest counts as the falls do
    downs = torch.stack(downs, dim=1)
    sim = torch.stack(sims, dim=1)
    # similarity after step t is sims[t]; a world that finished in step t was reset in it, so its
    # sims[t] is of the next episode's start: scored are sims[0 .. lengths - 1], or up to sims[lengths]
    # for a world still in its episode when the run stopped (``steps`` short of the full length)
    valid = torch.arange(sim.shape[1], device=sim.device)[None, :] < (lengths + alive.long())[:, None]
    full = length + int(length < int(env.max_episode_length))  # samples of a world that never fell
    total = 100.0 * (sim * valid).sum(1)
    up = torch.cat((torch.ones_like(downs[:, :1]), ~downs), dim=1)[:, : sim.shape[1]] & valid  # (N, steps + 1)
    out = {"score": total / valid.sum(1), "score_falls_as_zero": total / full,
           "score_down_as_zero": 100.0 * (sim * up).sum(1) / full,
           "lengths": lengths, "num_frames": num_frames, "fell": fell, "similarity": sim,
           "time_down": downs.float().mean(1), "ended_down": fell | downs[:, -ENDED_DOWN_STEPS:].all(1)}
    if record:
        out["frames"] = torch.stack(env.recorder, dim=1)
        env.recorder = None
    return out


@torch.no_grad()
def text_baselines(env) -> dict:
    """Scores without a trained HLC: a fresh random LLC latent every HLC step, and each clip held at one
    latent (the LLC's first latent of every clip) for the whole episode, one clip per world, of which
    the best is reported and then scored again from every world's start (``..._all_starts``: the fair
    comparison with a trained policy, which is scored over all starts); with fall rates and episode
    lengths (HLC steps), from the same starts as :func:`run_text_episode`'s."""
    gen = torch.Generator(device=env.device).manual_seed(0)
    pool = env.llc_latents

    def random_latent(obs, step):
        return pool[torch.randint(len(pool), (env.num_envs,), device=env.device, generator=gen)]

    rand = run_text_episode(env, random_latent)
    clips, firsts = _clip_first_latents(env)
    held = _hold_latents(env, firsts)
    scores, lengths, fell = held["score"], held["lengths"], held["fell"]
    k = int(scores.argmax())
    best_clip = int(clips[k])
    names = getattr(env.llc, "clip_names", None)
    # the best of 93 one-world screenings is biased upwards (the max of noisy numbers, each from one
    # start): the chosen clip's latent is scored again from every world's start
    z_best = pool[firsts[k]].expand(env.num_envs, -1)
    every = run_text_episode(env, lambda obs, step: z_best)
    return {"random_latent_score": round(float(rand["score"].mean()), 3),
            "random_latent_score_falls_as_zero": round(float(rand["score_falls_as_zero"].mean()), 3),
            "random_latent_fall_rate": float(rand["fell"].float().mean()),
            "random_latent_down_rate": float(rand["ended_down"].float().mean()),
            "random_latent_score_down_as_zero": round(float(rand["score_down_as_zero"].mean()), 3),
            "random_latent_episode_hlc_steps": float(rand["lengths"].float().mean()),
            "best_clip_latent_score": round(float(scores[k]), 3),
            "best_clip": names[best_clip] if names else best_clip,
            "best_clip_fell": bool(fell[k]), "best_clip_episode_hlc_steps": int(lengths[k]),
            "best_clip_latent_score_all_starts": round(float(every["score"].mean()), 3),
            "best_clip_latent_score_all_starts_falls_as_zero": round(float(every["score_falls_as_zero"].mean()), 3),
            "best_clip_latent_fall_rate_all_starts": float(every["fell"].float().mean()),
            "best_clip_latent_down_rate_all_starts": float(every["ended_down"].float().mean()),
            "best_clip_latent_score_all_starts_down_as_zero": round(float(every["score_down_as_zero"].mean()), 3),
            "clip_latent_fall_rate": float(fell.float().mean()),
            "clip_latent_episode_hlc_steps": float(lengths.float().mean())}


def gif_worlds(ep: dict) -> tuple[int, int | None]:
    """The worlds whose episodes become GIFs: the highest score with the steps after a fall as 0 (the skill
    held, not a 2-second episode whose fall lands in a pose that matches the text), and, when that world spent
    time down (head under DOWN_HEAD_HEIGHT), the highest score with those steps as 0 too, if another world:
    the scorer may like a humanoid lying with its arms up for "raise both arms", while "lie down" should
    lie, so both are shown rather than one rule chosen for every instruction."""
    best = int(ep["score_falls_as_zero"].argmax())
    upright = int(ep["score_down_as_zero"].argmax())
    if float(ep["time_down"][best]) == 0.0 or upright == best or float(ep["score_down_as_zero"][upright]) <= 0.0:
        return best, None
    return best, upright


@torch.no_grad()
def evaluate_text_policy(runner, out_dir: str | Path, *, scorer_name: str, renderer=None, fps: float = 30.0,
                         original_text: str | None = None) -> dict:  # fmt: skip
    """One deterministic full-length episode in every world (see :func:`run_text_episode`); writes
    scores.json, states.npz, best_episode.gif, curves.png. ``original_text`` (the user's words, for a
    policy trained on their rewrite) scores the same episodes against that text too, under
    ``scores["original_text"]``: the number to compare with a policy trained on the words themselves."""
    import imageio

    from ..envs import DOWN_HEAD_HEIGHT
    from ..plots import plot_scalars, read_scalars

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = runner.env
    policy = runner.get_inference_policy(device=env.device)
    ep = run_text_episode(env, lambda obs, step: policy(obs), record=True)
    frames, sim, lengths, per_world = ep["frames"], ep["similarity"], ep["lengths"], ep["score"] / 100.0
    best, upright = gif_worlds(ep)
    scores = {
        "text": env.text,
        "scorer": scorer_name,
        "episode": "full length (ends early only on a fall), from the same start states as every scored policy",
        "similarity_score": round(100.0 * float(per_world.mean()), 3),
        "best_world": best,  # the world of best_episode.gif
        "similarity_score_best_world": round(100.0 * float(per_world[best]), 3),
        "similarity_score_falls_as_zero_best_world": round(float(ep["score_falls_as_zero"][best]), 3),
        "best_world_fell": bool(ep["fell"][best]),
        "similarity_score_falls_as_zero": round(float(ep["score_falls_as_zero"].mean()), 3),
        "similarity_score_down_as_zero": round(float(ep["score_down_as_zero"].mean()), 3),
        "mean_episode_length_hlc_steps": float(lengths.float().mean()),
        "fall_rate": float(ep["fell"].float().mean()),
        "down_rate": float(ep["ended_down"].float().mean()),  # fell, or lay on the ground over the last second
        "time_down": round(float(ep["time_down"].mean()), 3),  # share of the episode on the ground or fallen
        "best_world_ended_down": bool(ep["ended_down"][best]),
        "best_world_time_down": round(float(ep["time_down"][best]), 3),
        "down_head_height": DOWN_HEAD_HEIGHT,
        "num_worlds": env.num_envs,
    }
    if upright is not None:  # the GIF's world spent time down: the best upright one too (best_upright_episode.gif)
        scores["best_upright_world"] = upright
        scores["similarity_score_down_as_zero_best_upright_world"] = round(float(ep["score_down_as_zero"][upright]), 3)
    if env.cfg_hlc.early_termination:  # the same policy scored with training's similarity-drop rule on
        cut = run_text_episode(env, lambda obs, step: policy(obs), similarity_termination=True)
        scores["similarity_score_drop_rule"] = round(float(cut["score"].mean()), 3)
        scores["mean_episode_length_hlc_steps_drop_rule"] = float(cut["lengths"].float().mean())
    if original_text is not None and original_text != env.text:
        trained_on = env.text
        env.set_text(original_text)
        # the policy and the starts are deterministic, so on the CPU these are the same episodes scored
        # against the other text; on a GPU (MuJoCo-Warp is not bit-reproducible there) the same starts
        try:
            other = run_text_episode(env, lambda obs, step: policy(obs))
        finally:
            env.set_text(trained_on)
        scores["original_text"] = {"text": original_text,
                                   "similarity_score": round(float(other["score"].mean()), 3),
                                   "similarity_score_falls_as_zero": round(float(other["score_falls_as_zero"].mean()), 3),
                                   "fall_rate": float(other["fell"].float().mean()),
                                   "down_rate": float(other["ended_down"].float().mean())}
    write_json_atomic(scores, out_dir / "scores.json")
    tmp = out_dir / "states.tmp.npz"
    np.savez_compressed(tmp, body_pos=frames[..., :3].cpu().numpy(), body_rot=frames[..., 3:].cpu().numpy(),
                        similarity=sim.cpu().numpy(), episode_length_hlc_steps=lengths.cpu().numpy(),
                        num_frames=ep["num_frames"].cpu().numpy(),
                        body_names=np.array(env.body_names))
    os.replace(tmp, out_dir / "states.npz")
    if upright is None:  # an earlier evaluation's in this folder would not be of these scores
        (out_dir / "best_upright_episode.gif").unlink(missing_ok=True)
    for world, name in ((best, "best_episode.gif"), (upright, "best_upright_episode.gif")):
        if renderer is None or world is None:
            continue
        t_end = int(ep["num_frames"][world])  # frames after it are of the next episode
        images = [renderer.render_poses(frames[world, t : t + 64]).clone() for t in range(0, t_end, 64)]
        video = (torch.cat(images)[:t_end].clamp(0, 1) * 255).to(torch.uint8).cpu().numpy()
        tmp = temporary_beside(out_dir / name)
        imageio.mimsave(tmp, list(video), duration=1000.0 / fps, loop=0)
        os.replace(tmp, out_dir / name)
    logs = Path(runner.logger.log_dir) if runner.logger.log_dir else None
    if logs is not None and any(logs.glob("events.out.tfevents*")):
        try:
            # every policy selection restarts all worlds at spread episode lengths: the short episodes just after
            # pull the episode means down for a few iterations (dotted lines), training is not lost there
            scalars = read_scalars(logs)
            marks = scalars.get("Selection/score_falls_as_zero", ([], []))[0][1:-1]
            plot_scalars(logs, ["Train/mean_reward", "/similarity", "/reward_text", "Train/mean_episode_length",
                                "Loss/value", "Policy/mean_std", "Selection/score_falls_as_zero"], out_dir / "curves.png",
                         title=f"HLC: {env.text}" + ("  (dotted: policy selections, every world restarted)" if marks else ""),
                         marks=marks, scalars=scalars)
        except ValueError as exc:  # nothing logged yet (a run stopped in its first iteration)
            print(f"no curves.png: {exc}")
    return scores
