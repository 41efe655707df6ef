"""Stick-figure rendering of body trajectories with matplotlib (Agg, no display needed).

Input is world body positions ``body_pos`` (T, B, 3) [m], z up, with the skeleton's
``parent_indices`` (-1 for the root, body 0 = pelvis); or (T, K, B, 3) for K figures per frame,
the first drawn grey (e.g. the reference next to a simulated tracker). The camera follows the
(first figure's) pelvis: each frame is a fixed-size box centred on its ground projection, so
travel never shrinks the figure. Bodies named ``right_*`` are drawn red, ``left_*`` blue.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import imageio.v2 as imageio  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["render_stick_figure_gif", "render_stick_figure_png"]

_HALF_WIDTH = 1.0  # [m] half side of the box around the pelvis
_HEIGHT = 2.0  # [m] box height above the ground


def _as_array(body_pos) -> np.ndarray:
    """(T, B, 3) or (T, K, B, 3) array or tensor -> (T, K, B, 3) float64."""
    pos = np.asarray(body_pos.detach().cpu() if hasattr(body_pos, "detach") else body_pos, dtype=np.float64)
    if pos.ndim == 3:
        pos = pos[:, None]
    if pos.ndim != 4 or pos.shape[-1] != 3:
        raise ValueError(f"body_pos must be (T, B, 3) or (T, K, B, 3), got {pos.shape}")
    return pos


def _bone_colors(parent_indices: Sequence[int], body_names: Sequence[str] | None) -> list[str]:
    if body_names is None:
        return ["k"] * len(parent_indices)
    return ["tab:red" if n.startswith("right") else "tab:blue" if n.startswith("left") else "k" for n in body_names]


def _grid_lines(c: float, spacing: float = 0.25) -> np.ndarray:
    """World-fixed ground grid coordinates [m] inside [c - half width, c + half width] (they scroll as the camera moves)."""
    first = np.ceil((c - _HALF_WIDTH) / spacing) * spacing
    return np.arange(first, c + _HALF_WIDTH + 1e-9, spacing)


def _draw(ax, figures: np.ndarray, parents: Sequence[int], colors: list[str], label: str | None) -> None:
    """One frame, ``figures`` (K, B, 3) or (B, 3), into a 3D axis with a ground grid, centred on the first pelvis."""
    figures = figures.reshape(-1, *figures.shape[-2:])
    cx, cy = figures[0, 0, 0], figures[0, 0, 1]
    ax.set_xlim(cx - _HALF_WIDTH, cx + _HALF_WIDTH)
    ax.set_ylim(cy - _HALF_WIDTH, cy + _HALF_WIDTH)
    ax.set_zlim(0.0, _HEIGHT)
    ax.set_box_aspect((2 * _HALF_WIDTH, 2 * _HALF_WIDTH, _HEIGHT), zoom=1.25)
    for x in _grid_lines(cx):
        ax.plot([x, x], [cy - _HALF_WIDTH, cy + _HALF_WIDTH], [0, 0], color="0.8", lw=0.6)
    for y in _grid_lines(cy):
        ax.plot([cx - _HALF_WIDTH, cx + _HALF_WIDTH], [y, y], [0, 0], color="0.8", lw=0.6)
    for k, pos in enumerate(figures):
        ghost = len(figures) > 1 and k == 0
        for i, p in enumerate(parents):
            if p >= 0:
                ax.plot(*pos[[p, i]].T, color="0.65" if ghost else colors[i], lw=2.5, solid_capstyle="round")
        ax.scatter(*pos.T, s=8, color="0.65" if ghost else "k", depthshade=False)
    ax.plot([cx], [cy], [0.0], marker="x", color="0.4")  # pelvis ground projection
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([0, 0.5, 1.0, 1.5, 2.0])
    ax.tick_params(labelsize=6, pad=0)
    for pane in (ax.xaxis.pane, ax.yaxis.pane, ax.zaxis.pane):
        pane.set_alpha(0.0)
    if label:
        ax.set_title(label, fontsize=8)


def _figure_frame(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def render_stick_figure_gif(
    body_pos,
    parent_indices: Sequence[int],
    out_path: str | Path,
    fps: float = 30,
    title: str | None = None,
    stride: int = 1,
    body_names: Sequence[str] | None = None,
    elev: float = 15.0,
    azim: float = -60.0,
) -> Path:
    """Write a GIF of every ``stride``-th frame of ``body_pos`` (T, [K,] B, 3) [m], played at ``fps / stride``."""
    pos, fps = _as_array(body_pos)[::stride], float(fps)
    colors = _bone_colors(parent_indices, body_names)
    fig = plt.figure(figsize=(4, 4), dpi=80)
    frames = []
    for t, p in enumerate(pos):
        fig.clf()
        ax = fig.add_subplot(projection="3d")
        ax.view_init(elev=elev, azim=azim)
        _draw(ax, p, parent_indices, colors, f"{title or ''}  t={t * stride / fps:.2f}s".strip())
        frames.append(_figure_frame(fig))
    plt.close(fig)
    out_path = Path(out_path)
    imageio.mimsave(out_path, frames, duration=1000.0 * stride / fps, loop=0)
    return out_path


def render_stick_figure_png(
    body_pos,
    parent_indices: Sequence[int],
    out_path: str | Path,
    num_frames: int = 8,
    cols: int = 4,
    fps: float = 30,
    title: str | None = None,
    body_names: Sequence[str] | None = None,
    elev: float = 15.0,
    azim: float = -60.0,
) -> Path:
    """Write a PNG grid of ``num_frames`` evenly spaced frames of ``body_pos`` (T, [K,] B, 3) [m]."""
    pos, fps = _as_array(body_pos), float(fps)
    idx = np.linspace(0, len(pos) - 1, min(num_frames, len(pos))).round().astype(int)
    rows = -(-len(idx) // cols)
    colors = _bone_colors(parent_indices, body_names)
    fig = plt.figure(figsize=(3 * cols, 3 * rows), dpi=80)
    for k, t in enumerate(idx):
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        ax.view_init(elev=elev, azim=azim)
        _draw(ax, pos[t], parent_indices, colors, f"frame {t}  t={t / fps:.2f}s")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path)
    plt.close(fig)
    return out_path


def render_stick_figure_grid_gif(
    clips: Sequence,
    parent_indices: Sequence[int],
    out_path: str | Path,
    titles: Sequence[str] | None = None,
    fps: float = 30,
    stride: int = 2,
    cols: int = 4,
    elev: float = 15.0,
    azim: float = -60.0,
) -> Path:
    """A GIF with one panel per clip; each clip is (T, [K,] B, 3) [m] (first figure grey when K > 1).

    Clips are cut to the shortest length; every ``stride``-th frame is drawn.
    """
    arrays = [_as_array(c) for c in clips]
    length = min(len(a) for a in arrays)
    rows = -(-len(arrays) // cols)
    colors = _bone_colors(parent_indices, None)
    fig = plt.figure(figsize=(2.6 * cols, 2.6 * rows), dpi=70)
    frames = []
    for t in range(0, length, stride):
        fig.clf()
        for k, a in enumerate(arrays):
            ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
            ax.view_init(elev=elev, azim=azim)
            _draw(ax, a[t], parent_indices, colors, titles[k] if titles else None)
        fig.tight_layout()
        frames.append(_figure_frame(fig))
    plt.close(fig)
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(out_path, frames, duration=1000.0 * stride / float(fps), loop=0)
    return out_path
