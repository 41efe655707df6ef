"""Training-curve PNGs from TensorBoard events."""

from __future__ import annotations

import pytest
from torch.utils.tensorboard import SummaryWriter

from anyskill.plots import plot_scalars, read_scalars


def test_reads_and_plots_scalars(tmp_path):
    writer = SummaryWriter(str(tmp_path))
    for step in range(5):
        writer.add_scalar("Loss/disc", 1.0 / (step + 1), step)
    writer.close()
    steps, values = read_scalars(tmp_path)["Loss/disc"]
    assert steps == [0, 1, 2, 3, 4] and values[-1] == pytest.approx(0.2)
    out = plot_scalars(tmp_path, ["Loss/disc", "absent"], tmp_path / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="none of the requested"):
        plot_scalars(tmp_path, ["absent"], tmp_path / "none.png")
