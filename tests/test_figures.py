"""Fig. 5-style figures (callibench.viz.figures): the title fits the figure with one or two
method columns, and a figure whose title already fits is drawn as before."""

from __future__ import annotations

from pathlib import Path

import pytest

from callibench.leaderboard import load_result_rows
from callibench.viz import figures

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "leaderboard" / "results"


def _draw(monkeypatch, tmp_path, names: list[str]):
    """plot_figures on the committed rows of ``names``; returns (written paths, the figures drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kept = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: kept.append(fig))  # keep them to measure
    paths = figures.plot_figures(load_result_rows([RESULTS / n for n in names]), RESULTS, tmp_path)
    monkeypatch.setattr(plt, "close", real_close)
    return paths, kept


def _check_title_inside(fig) -> None:
    renderer = fig.canvas.get_renderer()
    title = fig._suptitle
    bb = title.get_window_extent(renderer)
    assert 0 <= bb.x0 and bb.x1 <= fig.bbox.width and 0 <= bb.y0 and bb.y1 <= fig.bbox.height, (bb, fig.bbox)
    for ax in fig.axes:  # nothing under the title: the axes and their column titles lie below it
        assert ax.get_tightbbox(renderer).y1 <= bb.y0 + 1.0
    assert title.get_text().replace("\n", " ").startswith("synthetic")


@pytest.mark.parametrize("names,columns", [
    (["skeleton__fonts__clerical__s__sim.jsonl"], 2),  # one method: input + 1
    (["oracle__callibench-demo__collected__s.jsonl", "skeleton__callibench-demo__collected__s__sim.jsonl"], 3),
])
def test_title_fits_with_one_or_two_methods(monkeypatch, tmp_path, names, columns):
    paths, figs = _draw(monkeypatch, tmp_path, names)
    assert len(paths) == len(figs) == 1 and paths[0].is_file()
    fig = figs[0]
    assert max(ax.get_subplotspec().colspan.stop for ax in fig.axes) == columns
    _check_title_inside(fig)
    # the title had to be wrapped here: it is longer than a 2- or 3-column figure is wide
    assert "\n" in fig._suptitle.get_text()


def test_title_that_fits_is_left_alone(monkeypatch, tmp_path):
    # every committed line of the Regular scans: a figure with many method columns, wide enough
    # for its title on one line
    names = sorted(p.name for p in RESULTS.glob("*__fonts__regular__*.jsonl"))
    paths, figs = _draw(monkeypatch, tmp_path, names)
    assert len(figs) == 1 and max(ax.get_subplotspec().colspan.stop for ax in figs[0].axes) >= 4
    assert "\n" not in figs[0]._suptitle.get_text()
    _check_title_inside(figs[0])
    # the committed figure of the same rows (leaderboard/make.sh): the same bytes
    assert paths[0].read_bytes() == (REPO / "leaderboard" / "figures" / "fonts__regular.png").read_bytes()
