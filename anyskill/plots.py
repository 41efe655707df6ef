"""PNG plots of training curves from TensorBoard event files (matplotlib, Agg)."""

from __future__ import annotations

import os
from pathlib import Path

from .atomic_io import temporary_beside

__all__ = ["read_scalars", "plot_scalars"]


def read_scalars(log_dir: str | Path) -> dict[str, tuple[list[int], list[float]]]:
    """{tag: (steps, values)} of every scalar in the event files under ``log_dir``."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    acc.Reload()
    return {t: ([e.step for e in acc.Scalars(t)], [e.value for e in acc.Scalars(t)]) for t in acc.Tags()["scalars"]}


def plot_scalars(log_dir: str | Path, tags: list[str], out: str | Path, *, title: str | None = None, cols: int = 3,
                 marks: list[int] | None = None, scalars: dict | None = None) -> Path:
    """One small panel per tag (those present), written to ``out`` as PNG; ``marks``: iterations drawn as faint
    dotted vertical lines in every panel (e.g. where every world was restarted); ``scalars``: what
    :func:`read_scalars` returned for ``log_dir``, if the caller has read it already."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_scalars(log_dir) if scalars is None else scalars
    tags = [t for t in tags if t in data]
    if not tags:
        raise ValueError(f"none of the requested scalars are in {log_dir}")
    rows = (len(tags) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.6 * rows), squeeze=False)
    for ax, tag in zip(axes.flat, tags):
        steps, values = data[tag]
        for m in marks or ():
            ax.axvline(m, color="0.6", lw=0.6, ls=":", zorder=0)
        ax.plot(steps, values, lw=1.2)
        ax.set_title(tag, fontsize=9)
        ax.set_xlabel("iteration", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(tags):]:
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_beside(out)  # an earlier run's curves stay whole if this one is cut mid-write
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, out)
    return out
