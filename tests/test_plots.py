"""Figures render as PNG and PDF from a tiny stored sweep (N = 30-60, reference engine);
every plot function returns its Figure, draws into given axes and picks no backend."""

import subprocess
import sys

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Arc

from openmm_chain import plots
from openmm_chain.chain import make_chain
from openmm_chain.networks import end_hub, make_network
from openmm_chain.observables import node_ratios
from openmm_chain.relax import relax
from openmm_chain.store import ResultsStore
from openmm_chain.sweep import Sweep, run_trial
from openmm_chain.theory import expected_ratio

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
    assert len(paths) == 2, f"expected a PNG and a PDF, found {paths!r}"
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
    fig = plots.fig3(rows)
    assert any("1 trial(s) not converged" in t.get_text() for t in fig.axes[0].texts)
    _check_files(plots.save_figure(fig, tmp_path, "f3"), "f3")


def test_empty_figure_still_writes_files(tmp_path):
    for fig in ("1", "2", "3", "4", "5", "6"):
        paths = plots.draw(fig, [], tmp_path)
        assert len(paths) == 2 and all(p.exists() for p in paths)


def test_fig5_sketch_and_rewiring_panel(figure_rows):
    fig = plots.fig5(figure_rows["5"])
    sketch, panel = fig.axes[:2]
    # (a) one arc per spring of the N = 8, H = 1 End-Hub network
    arcs = [p for p in sketch.patches if isinstance(p, Arc)]
    assert len(arcs) == end_hub(8, 1, 0.0).number_of_edges()
    # (b) one mean curve per N, and the theory line
    labels = panel.get_legend_handles_labels()[1]
    assert any(lab.startswith("N = 40") for lab in labels)
    assert any(lab.startswith("N = 60") for lab in labels)
    assert any(lab.startswith("theory") for lab in labels)
    plt.close(fig)


@pytest.mark.parametrize("figure", ["3", "4"])
def test_one_panel_figure_draws_into_given_axes(figure, figure_rows):
    rows = figure_rows[figure]
    if figure == "4":  # one panel per generator reading: one reading, one panel
        rows = [r for r in rows if "min_degree" in r["params"]]
    fig, ax = plt.subplots()
    out = getattr(plots, f"fig{figure}")(rows, ax=ax)
    assert out is fig and ax.lines and ax.get_ylabel() == plots.DRG2
    plt.close(fig)


def test_fig4_draws_both_readings_into_given_axes(figure_rows):
    fig, axes = plt.subplots(2, 1)
    assert plots.fig4(figure_rows["4"], ax=axes) is fig
    assert all(a.lines for a in axes)
    with pytest.raises(ValueError, match="ax: expected 2 Axes for this figure, found 1"):
        plots.fig4(figure_rows["4"], ax=axes[:1])
    plt.close(fig)


def test_many_panel_figures_draw_into_given_axes(figure_rows):
    fig, axes = plt.subplots(1, 2)
    assert plots.fig6(figure_rows["6"], ax=axes) is fig
    assert all(a.lines for a in axes)
    # the sketch and one panel per rewiring reading
    with pytest.raises(ValueError, match="ax: expected 3 Axes for this figure, found 1"):
        plots.fig5(figure_rows["5"], ax=axes[:1])
    with pytest.raises(TypeError, match="ax: expected a matplotlib Axes"):
        plots.fig3(figure_rows["3"], ax="left")
    with pytest.raises(ValueError, match="projection='3d'"):
        plots.fig1(figure_rows["1"], ax=axes)
    fig3d = plt.figure()
    main = fig3d.add_subplot(1, 2, 1, projection="3d")
    assert plots.fig1(figure_rows["1"], ax=(main, fig3d.add_subplot(1, 2, 2))) is fig3d
    plt.close("all")


@pytest.fixture(scope="module")
def relaxed():
    chain = make_chain(make_network("ws", 60, k=6, p=0.7, rng=3), 0.9, rng=4)
    return chain, relax(chain, engine="reference")


def test_plot_state_positions_and_histogram(relaxed):
    chain, state = relaxed
    fig = plots.plot_state(state, chain)
    pos, hist = fig.axes
    # the relaxed positions are drawn as they are
    np.testing.assert_array_equal(pos.lines[-1].get_ydata(), state.x)
    # every kept mass is in the histogram, the theory line sits at 1/psi
    ratios = node_ratios(chain.x0, state.x)
    assert sum(p.get_height() for p in hist.patches) == ratios.size
    assert hist.lines[0].get_xdata()[0] == pytest.approx(expected_ratio(0.9))
    plt.close(fig)


@pytest.mark.parametrize("dim", [2, 3])
def test_plot_state_network_in_two_and_three_dimensions(dim):
    from openmm_chain.spatial import lattice, positions

    graph = lattice(60, dim)
    chain = make_chain(graph, 0.5, x0=positions(graph), rng=1)
    state = relax(chain, engine="reference")
    fig = plots.plot_state(state, chain)
    net, hist = fig.axes
    assert len(net.collections) == 2  # springs before, springs after
    np.testing.assert_array_equal(net.collections[1].get_segments()[0],
                                  state.x[chain.edges[0]][:, :2])
    assert sum(p.get_height() for p in hist.patches) > 0
    assert hist.get_xlabel() == r"$|x_f|/|x_0|$ per mass"
    plt.close(fig)


def test_plot_state_refuses_another_chains_state(relaxed):
    chain, state = relaxed
    other = make_chain(make_network("ws", 40, k=4, p=0.5, rng=3), 0.5, rng=4)
    with pytest.raises(ValueError, match=r"state: expected positions of the chain's shape"):
        plots.plot_state(state, other)


def test_no_module_chooses_a_backend():
    # A notebook's backend must survive importing and calling the plot functions.
    code = """
import matplotlib
matplotlib.use("svg")
import numpy as np
import openmm_chain.plots, openmm_chain.bench
from openmm_chain.trajectory import plot_relaxation
plot_relaxation(np.arange(3.0), np.ones((3, 4)))
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def test_bad_figure_name(tmp_path):
    with pytest.raises(ValueError, match="figure: expected one of 1, 2, 3, 4, 5, 6, found '7'"):
        plots.draw("7", [], tmp_path)


@pytest.mark.parametrize("figure, titles", [
    ("4", ["(a) scale-free, minimum weight 3", "(b) control: scale-free, mean degree held at 6"]),
    ("5", ["(b) End-Hub, H = 3 hubs per end, rewiring keeps the ordinary node",
           "(c) End-Hub, H = 3 hubs per end, rewiring keeps the hub"]),
])
def test_figs_4_and_5_show_both_readings(figure, titles, figure_rows):
    fig = getattr(plots, f"fig{figure}")(figure_rows[figure])
    got = [ax.get_title() for ax in fig.axes]
    for t in titles:
        assert any(t in g for g in got), (t, got)
    panels = fig.axes if figure == "4" else fig.axes[1:]  # Fig. 5: after the sketch
    assert len(panels) == 2 and all(ax.lines for ax in panels)  # data, not only titles
    plt.close(fig)
