"""Pick the text-vs-humanoid scorer: CLIP where its weights are at hand, else the offline scorer.

``auto`` (the default of ``train-text``) uses CLIP when a checkpoint file is given or the hub
weights are already cached locally, and otherwise, or if loading fails, says so in one line and
uses the offline scorer. ``clip`` and ``offline`` use exactly that model or fail with its reason.
``clip-untrained`` is CLIP's architecture with random weights, for ``bench-text`` only: it times
render + encode in the loop where no weights are at hand; its scores mean nothing.
"""

from __future__ import annotations

__all__ = ["SCORER_KINDS", "BENCH_SCORER_KINDS", "build_scorer"]

SCORER_KINDS = ("auto", "clip", "offline")
BENCH_SCORER_KINDS = SCORER_KINDS + ("clip-untrained",)


def build_scorer(kind: str = "auto", *, renderer=None, device: str = "cpu", clip_checkpoint: str | None = None,
                 clip_model: str | None = None, clip_pretrained: str | None = None, scene_object=None, log=print):
    """(scorer, name): a scorer with ``agent_features(env)`` and ``text_features(texts)``, and what it is.
    ``scene_object`` (an :class:`~anyskill.scene.SceneObject`) gives the offline scorer its object
    phrases; CLIP sees the object in the renderer's images."""
    from .clip_scorer import DEFAULT_MODEL, DEFAULT_PRETRAINED, ClipScorer, ClipUnavailable, clip_weights_cached, load_clip

    if kind not in BENCH_SCORER_KINDS:
        raise ValueError(f"scorer must be one of {SCORER_KINDS}, got {kind!r}")
    model, tag = clip_model or DEFAULT_MODEL, clip_pretrained or DEFAULT_PRETRAINED
    if kind == "clip-untrained":
        import open_clip

        net = open_clip.create_model(model, pretrained=None, device=device).eval()
        name = f"open_clip {model} with random weights (timing only: its scores mean nothing)"
        return ClipScorer(net, open_clip.get_tokenizer(model), renderer, device=device, name=name), name
    if kind == "clip" or (kind == "auto" and (clip_checkpoint or clip_weights_cached(model, tag))):
        try:
            net, tokenizer = load_clip(model, tag, clip_checkpoint, device=device)
            name = f"open_clip {model} {clip_checkpoint or tag}"
            return ClipScorer(net, tokenizer, renderer, device=device, name=name), name
        except ClipUnavailable as exc:
            if kind == "clip":
                raise
            log(f"{exc}; using the offline scorer")
    elif kind == "auto":
        log(f"CLIP {model} weights ({tag}) are not cached here and no --clip-checkpoint was given; using the offline scorer")
    from .offline_scorer import OfflineScorer
    from .pose_captioner import PoseCaptioner

    if scene_object is None:
        return OfflineScorer(device=device), "offline pose-caption scorer (MiniLM all-MiniLM-L6-v2)"
    scorer = OfflineScorer(PoseCaptioner(scene_object=scene_object), device=device)
    return scorer, f"offline pose-caption scorer (MiniLM all-MiniLM-L6-v2) with {scene_object.scene.noun} phrases"
