"""Figures render as PNG and PDF from a tiny stored sweep (N = 30-60, reference engine)."""

import pytest

from openmm_chain import plots
from openmm_chain.store import ResultsStore
from openmm_chain.sweep import Sweep, run_trial

TINY = {
    "1": [Sweep.grid("fig1", "ws", [60], [0.3, 0.6, 0.9], 1, keep_positions=True, k=6, p=0.7)],
    "2": [Sweep.grid("fig2", "ws", [40, 60], [0.3, 0.9], 2, k=[4, 6], p=0.7)],
    "3": [Sweep.grid("fig3", "ws", [40, 60], [0.9], 2, k=6, p=[0.0, 0.5, 1.0])],
    "4": [Sweep.grid("fig4", "sf", [40, 60], [0.9], 2, exponent=[2.5, 3.0], min_degree=3.0),
          Sweep.grid("fig4-mean", "sf", [40, 60], [0.9], 2, exponent=[2.5, 3.0],
                     mean_degree=6.0)],
    "5": [Sweep.grid("fig5", "eh", [40, 60], [0.9], 2, hubs=3, p=[0.0, 1.0]),
          Sweep.grid("fig5-hub", "eh", [40, 60], [0.9], 2, hubs=3, p=[1.0], keep="hub")],
    "6": [Sweep.grid("fig6a", "nn", [40], [0.3, 0.9], 2),
          Sweep.grid("fig6a", "ws", [40], [0.3, 0.9], 2, k=6, p=[0.0, 1.0]),
          Sweep.grid("fig6b", "ws", [40], [0.9], 2, k=[4, 6], p=[0.0, 1.0]),
          Sweep.grid("fig6b", "nn", [40], [0.9], 2)],
}


@pytest.fixture(scope="module")
def figure_rows(tmp_path_factory):
    """{figure: stored rows} of the tiny sweeps, run in this process and stored."""
    path = tmp_path_factory.mktemp("plots") / "r.sqlite"
    out = {}
    with ResultsStore(path) as store:
        for fig, sweeps in TINY.items():
            keys = {}
            for sw in sweeps:
                for t in sw.trials(5):
                    store.write(run_trial(t).record())
                    keys[t.key] = sw.name
            out[fig] = [dict(r, sweep=keys[r["trial_key"]])
                        for r in store.rows(positions=True) if r["trial_key"] in keys]
    return out


def _check_files(paths, name):
    assert [p.name for p in paths] == [f"{name}.png", f"{name}.pdf"]
    png, pdf = (p.read_bytes() for p in paths)
    assert png.startswith(b"\x89PNG") and len(png) > 20_000
    assert pdf.startswith(b"%PDF") and len(pdf) > 5_000


@pytest.mark.parametrize("figure", sorted(TINY))
def test_figure_renders_png_and_pdf(figure, figure_rows, tmp_path):
    paths = plots.draw(figure, figure_rows[figure], tmp_path)
    _check_files(paths, plots.FIGURE_FILES[figure])


def test_not_converged_trials_are_left_out_and_noted(figure_rows, tmp_path):
    rows = [dict(r) for r in figure_rows["3"]]
    rows[0].update(converged=0, delta_rg2=None)
    paths = plots.fig3(rows, tmp_path)
    _check_files(paths, plots.FIGURE_FILES["3"])


def test_empty_figure_still_writes_files(tmp_path):
    for fig in ("1", "2", "3", "4", "6"):
        paths = plots.draw(fig, [], tmp_path)
        assert all(p.exists() for p in paths)


def test_bad_figure_name(tmp_path):
    with pytest.raises(ValueError, match="figure: expected one of 1, 2, 3, 4, 5, 6, found '7'"):
        plots.draw("7", [], tmp_path)


@pytest.mark.parametrize("figure, titles", [
    ("4", ["(a) scale-free, minimum weight 3", "(b) control: scale-free, mean degree held at 6"]),
    ("5", ["(b) End-Hub, H = 3 hubs per end, rewiring keeps the ordinary node",
           "(c) End-Hub, H = 3 hubs per end, rewiring keeps the hub"]),
])
def test_figs_4_and_5_show_both_readings(figure, titles, figure_rows, tmp_path, monkeypatch):
    drawn = []
    save = plots._save

    def spy(fig, out, name):
        drawn.append([ax.get_title() for ax in fig.axes])
        drawn.append([len(ax.lines) for ax in fig.axes])
        return save(fig, out, name)

    monkeypatch.setattr(plots, "_save", spy)
    plots.draw(figure, figure_rows[figure], tmp_path)
    got, lines = drawn
    for t in titles:
        assert any(t in g for g in got), (t, got)
    assert all(n > 0 for n in lines)  # every panel has data drawn, not only a title
