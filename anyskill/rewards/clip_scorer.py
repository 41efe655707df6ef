"""CLIP (open_clip) as the agent-vs-text scorer: rendered worlds -> image features, text -> text features.

Weights come from open_clip's hub tag on a machine that has them cached or can download them
(default ``ViT-B-32`` / ``laion2b_s34b_b79k``, the official code's), or from a local checkpoint
file. Nothing is loaded at import. Images (N, H, W, 3) in [0, 1] are resized and normalised
with CLIP's mean and std on the device (the official code fed raw 0-255 floats: we don't),
and encoded in bfloat16 on the GPU. Text features are computed once per instruction.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from .compiled import CompiledOrEager

__all__ = ["ClipUnavailable", "load_clip", "clip_weights_cached", "ClipScorer"]

DEFAULT_MODEL = "ViT-B-32"
DEFAULT_PRETRAINED = "laion2b_s34b_b79k"


class ClipUnavailable(RuntimeError):
    """CLIP cannot be used here (package or weights missing); the message is one line saying which."""


def clip_weights_cached(model_name: str = DEFAULT_MODEL, pretrained: str = DEFAULT_PRETRAINED) -> bool:
    """Whether the hub weights of ``pretrained`` are already in the local Hugging Face cache (no network)."""
    try:
        from huggingface_hub import try_to_load_from_cache
        from open_clip import pretrained as oc_pretrained
    except ImportError:
        return False
    cfg = oc_pretrained.get_pretrained_cfg(model_name, pretrained) or {}
    repo = cfg.get("hf_hub", "").rstrip("/")
    if not repo:
        return False
    for filename in ("open_clip_model.safetensors", "open_clip_pytorch_model.bin"):
        if isinstance(try_to_load_from_cache(repo, filename), str):
            return True
    return False


def load_clip(model_name: str = DEFAULT_MODEL, pretrained: str | None = DEFAULT_PRETRAINED, checkpoint: str | Path | None = None,
              device: str | torch.device = "cpu"):
    """(model, tokenizer) with real weights from ``checkpoint`` (a file) or the ``pretrained`` tag."""
    try:
        import open_clip
    except ImportError:
        raise ClipUnavailable("open_clip_torch is not installed (pip install -e '.[clip]')") from None
    if checkpoint is not None and not Path(checkpoint).is_file():
        raise FileNotFoundError(f"CLIP checkpoint {checkpoint} does not exist")
    source = str(checkpoint) if checkpoint is not None else pretrained
    try:
        model = open_clip.create_model(model_name, pretrained=source, device=device, require_pretrained=True)
    except Exception as exc:  # no cached weights and no hub access, a wrong file, an unknown tag...
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ClipUnavailable(f"CLIP {model_name} weights {source!r} could not be loaded: {reason[:200]}") from None
    return model.eval(), open_clip.get_tokenizer(model_name)


class ClipScorer:
    """Cosine-ready CLIP features of the env's rendered worlds (``agent_features``) and of texts."""

    def __init__(self, model, tokenizer, renderer=None, *, device: str | torch.device = "cpu", bf16: bool = True,
                 pure_bf16: bool = False, name: str = f"open_clip {DEFAULT_MODEL} {DEFAULT_PRETRAINED}"):
        """``bf16`` (GPU only): encode under bfloat16 autocast (weights kept in float32); ``pure_bf16``
        (any device) casts the weights themselves to bfloat16 (no per-call casts, LayerNorm in bfloat16 too)."""
        import open_clip

        self.model, self.tokenizer, self.renderer, self.name = model, tokenizer, renderer, name
        self.device = torch.device(device)
        self.model.to(self.device)
        self.bf16 = bf16 and self.device.type == "cuda"
        self.pure_bf16 = bool(pure_bf16)
        if self.pure_bf16:
            self.model.to(torch.bfloat16)
        size = getattr(model.visual, "image_size", 224)
        self.image_size = tuple(size) if isinstance(size, (tuple, list)) else (size, size)
        mean = getattr(model.visual, "image_mean", None) or open_clip.OPENAI_DATASET_MEAN
        std = getattr(model.visual, "image_std", None) or open_clip.OPENAI_DATASET_STD
        self.mean = torch.tensor(mean, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(std, device=self.device).view(1, 3, 1, 1)
        self.context_length = getattr(tokenizer, "context_length", 77)
        self._compiled: CompiledOrEager | None = None  # see compile()

    def preprocess(self, images: Tensor) -> Tensor:
        """(N, H, W, 3) in [0, 1] -> (N, 3, h, w) resized to the model's input and normalised."""
        x = images.to(self.device, torch.float32).permute(0, 3, 1, 2)
        if tuple(x.shape[-2:]) != self.image_size:
            x = F.interpolate(x, size=self.image_size, mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)
        return (x - self.mean) / self.std

    def _encode(self, images: Tensor) -> Tensor:
        x = self.preprocess(images)
        if self.pure_bf16:
            return F.normalize(self.model.encode_image(x.to(torch.bfloat16)).float(), dim=-1)
        with torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.bf16):
            feats = self.model.encode_image(x)
        return F.normalize(feats.float(), dim=-1)

    def compile(self, enabled: bool = True, log=print) -> "ClipScorer":
        """Run the image path (preprocessing, encoder, normalisation) through ``torch.compile``, which fuses
        the encoder's LayerNorms, GELUs and casts around its matrix products. The first call of each batch
        size compiles; results match the eager path to bfloat16 rounding. If compiling fails, it says so in
        one line and runs eagerly from then on. ``enabled=False`` goes back to the eager path."""
        self._compiled = CompiledOrEager(self._encode, "the CLIP image encoder", log) if enabled else None
        return self

    @property
    def compiled(self) -> bool:
        """Whether :meth:`encode_images` runs compiled (:meth:`compile`, and it has not failed)."""
        return self._compiled is not None and self._compiled.compiled

    @torch.no_grad()
    def encode_images(self, images: Tensor) -> Tensor:
        """(N, D) unit image features."""
        return self._compiled(images) if self.compiled else self._encode(images)

    def agent_features(self, env) -> Tensor:
        """(N, D) features of every world as the renderer draws it now."""
        if self.renderer is None:
            raise ValueError("ClipScorer.agent_features needs a renderer")
        return self.encode_images(self.renderer.render())

    @torch.no_grad()
    def text_features(self, texts: Sequence[str]) -> Tensor:
        """(M, D) unit text features; empty or too-long texts are refused by name."""
        from .instruction_text import check_instruction

        count = (lambda t: len(self.tokenizer.encode(t)) + 2) if hasattr(self.tokenizer, "encode") else None  # + start, end
        for t in texts:
            check_instruction(t, count, self.context_length, "CLIP")
        tokens = self.tokenizer(list(texts)).to(self.device)
        feats = self.model.encode_text(tokens)  # once per instruction: float32, no autocast (bf16 weights stay bf16)
        return F.normalize(feats.float(), dim=-1)
