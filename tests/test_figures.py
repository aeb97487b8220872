"""Figures: IQM bands inside the score's range, legends outside the panels, episode
lengths on the disassembly panels, from metrics written like the reproduction's."""

from __future__ import annotations

from unittest import mock

import numpy as np
import pytest
from matplotlib.collections import PolyCollection

from reverse_rl.experiments.logging import csv_text
from reverse_rl.studies import figures
from reverse_rl.studies.table1 import Table1


def _write_metrics(exp, out, rng):
    """Noisy learning curves near the top of the range, where mean ± std would leave it."""
    updates, batch = 12, 512
    names = ["charts/global_step"]
    prefixes = ["assembly/"] if exp.config.algo == "ppo" else ["assembly/", "disassembly/"]
    for p in prefixes:
        names += [f"{p}eval/return_normalized", f"{p}eval/success_rate",
                  f"{p}rollout/ep_return_mean", f"{p}rollout/ep_length_mean"]  # fmt: skip
    rows = []
    for seed in exp.seeds:
        for u in range(updates):
            level = min(1.0, u / 6)
            values = []
            for name in names:
                if name == "charts/global_step":
                    values.append((u + 1) * batch)
                elif "length" in name:
                    values.append(float(int(exp.label("bricks")) + 20 * (1 - level) + rng.random()))
                elif "success" in name:
                    values.append(float(level >= 1.0 and rng.random() < 0.8))
                else:
                    values.append(float(np.clip(level + rng.normal(0, 0.2), 0, 1)))
            rows.append([seed, u, *values])
    folder = out / "runs" / exp.name
    folder.mkdir(parents=True)
    (folder / "metrics.csv").write_text(csv_text(["seed", "update", *names], rows))


def _bands(fig):
    for ax in fig.axes:
        for artist in ax.collections:
            if isinstance(artist, PolyCollection):
                yield ax, np.concatenate([p.vertices[:, 1] for p in artist.get_paths()])


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    experiments = Table1("fast", (100, 200, 300, 400, 500)).jobs(out)
    rng = np.random.default_rng(0)
    for exp in experiments:
        _write_metrics(exp, out, rng)
    kept, save = [], figures._save

    def keep(fig, stem):
        kept.append(fig)
        return save(fig, stem)

    with mock.patch.object(figures, "_save", keep):
        paths = figures.figure3(experiments, out) + figures.assembly_curves(experiments, out)[0]
    return paths, kept


def test_figures_are_written_with_bands_inside_the_range(drawn):
    paths, (fig3, curves) = drawn
    assert {p.suffix for p in paths} == {".png", ".pdf"}
    assert all(p.stat().st_size > 1000 for p in paths)
    for fig in (fig3, curves):
        assert "IQM" in fig._suptitle.get_text() and "clipped" in fig._suptitle.get_text()
        assert fig.legends and not any(ax.get_legend() for ax in fig.axes)  # one, outside
    returns = [ys for ax, ys in _bands(curves)]
    returns += [ys for ax, ys in _bands(fig3) if "return" in ax.get_ylabel()]
    assert returns and all(((ys >= 0) & (ys <= 1)).all() for ys in returns)


def test_disassembly_panels_show_episode_length_and_steps_in_thousands(drawn):
    _, (fig3, _) = drawn
    lower = [ax for ax in fig3.axes if ax.get_title().startswith("Disassembly")]
    assert len(lower) == 2
    for ax in lower:
        assert "episode length" in ax.get_ylabel()
        assert max(ys.max() for a, ys in _bands(fig3) if a is ax) > int(ax.get_title()[13:15])
    fig3.canvas.draw()
    labels = [t.get_text() for t in fig3.axes[0].get_xticklabels()]
    assert any(label.endswith("k") for label in labels), labels
