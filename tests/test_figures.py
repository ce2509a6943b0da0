"""Every figure of the kit is drawn in one style (prs3_env.figures): nothing overlaps once
drawn (tick labels, legends over data, titles over other axes), the reference is black and
dashed and no series shares its colour, the series are Okabe-Ito's, and each figure is written
as a 200-dpi PNG with PDF and SVG beside it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.harness import EpisodeResult, Trace
from prs3_env import figures

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"


@pytest.fixture
def drawn(monkeypatch):
    """Every figure saved during the test: (its overlaps, the colours of its lines, the
    reference lines' colours)."""
    seen: list[dict] = []
    save = figures.save

    def checked(fig, path, formats=figures.FORMATS):
        lines = [line for ax in fig.axes for line in ax.get_lines()]
        reference = [line for line in lines if line.get_label() == "reference"]
        seen.append({"overlaps": figures.overlaps(fig), "size": fig.get_size_inches(),
                     "reference": {line.get_color() for line in reference},
                     "series": {line.get_color() for line in lines if line not in reference}})
        return save(fig, path, formats)

    monkeypatch.setattr(figures, "save", checked)
    return seen


def _check_files(png: Path, size_inches) -> None:
    from PIL import Image

    for suffix in (".png", ".pdf", ".svg"):
        assert png.with_suffix(suffix).stat().st_size > 5_000, suffix
    with Image.open(png) as image:
        assert image.size == tuple(round(figures.DPI * s) for s in size_inches)
    assert png.with_suffix(".pdf").read_bytes().startswith(b"%PDF")
    assert b"<svg" in png.with_suffix(".svg").read_bytes()[:2000]


def _trace(n: int = 300, lag: float = 0.0) -> Trace:
    t = np.arange(n) * 0.01
    q_ref = 0.2 + 0.02 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.array([1.0, -0.5, 0.7])
    q = q_ref + lag * np.cos(2 * np.pi * 0.5 * t)[:, None]
    pose_ref = np.stack([0.02 * np.sin(t), 0.1 * np.sin(2 * t), -0.1 * np.cos(t)], axis=1)
    return Trace(t, q, q_ref, pose_ref + lag, pose_ref, 2.0 * np.sin(3 * t)[:, None] + 0 * q, q)


def _results(task: str = "tracking") -> list[EpisodeResult]:
    return [EpisodeResult(p, task, 0, {}, _trace(lag=lag)) for p, lag in
            (("pid", 1e-3), ("paden_panja", 2e-4), ("inverse_dynamics_tracking", 5e-4))]


def test_the_palette_is_okabe_itos_and_keeps_black_for_the_reference():
    assert len(set(figures.SERIES)) == len(figures.SERIES) == 7
    assert set(figures.SERIES) | {figures.REFERENCE["color"]} == set(figures.OKABE_ITO.values())
    assert figures.REFERENCE["color"] not in figures.SERIES


def test_the_joint_responses_have_an_error_panel_and_a_distinct_reference(tmp_path, drawn):
    from experiments.outputs import plot_joint_responses

    png = plot_joint_responses(_results(), "tracking", tmp_path / "tracking.png")
    (fig,) = drawn
    assert fig["overlaps"] == []
    assert fig["reference"] == {"#000000"} and "#000000" not in fig["series"]
    assert fig["series"] <= set(figures.SERIES)
    _check_files(png, fig["size"])


@pytest.mark.slow
def test_the_paper_figures_are_drawn_in_the_style(tmp_path, drawn):
    from experiments.paper_figures import plot_fig10, plot_joints, plot_task

    plot_joints(_results(), tmp_path / "fig9.png", "Fig. 9")
    plot_task(_results()[1], tmp_path / "fig7.png")
    freq = np.arange(1, 11) * 0.5
    law = {"rms_m": list(1e-4 * freq), "feasible_slope_m_per_hz": 1e-4,
           "feasible_intercept_m": 0.0, "slope_m_per_hz": 1e-4}
    data = {"frequency_hz": list(freq), "feasible": [True] * 8 + [False] * 2, "pid": law,
            "paden_panja": {**law, "rms_m": list(0.5e-4 * freq)}, "slope_ratio": 2.0,
            "feasible_slope_ratio": 2.0}
    plot_fig10([("nominal", data), ("as built", data)], tmp_path / "fig10.png")
    assert [f["overlaps"] for f in drawn] == [[], [], []]
    assert all("#000000" not in f["series"] for f in drawn[:2])
    for name, fig in zip(("fig9", "fig7", "fig10"), drawn, strict=True):
        _check_files(tmp_path / f"{name}.png", fig["size"])


@pytest.mark.slow
def test_the_committed_pages_figures_draw_without_overlaps(tmp_path, drawn):
    """The robustness box plot and the learning curves, from the committed documents (their
    tick labels overlapped before: the box plot's minor log labels, the curves' step counts)."""
    from experiments import comparison_report, learning_curves

    comparison_report.box_plot(json.loads((RESULTS / "robustness.json").read_text()),
                               tmp_path / "robustness.png")
    learning_curves.plot(json.loads((RESULTS / "learning_curves.json").read_text()),
                         tmp_path / "learning_curves.png")
    assert [f["overlaps"] for f in drawn] == [[], []]


def test_the_overlap_check_finds_what_collides(tmp_path):
    with figures.style():
        fig, ax = figures.subplots(figsize=(2.0, 2.0))
        ax.plot([0, 1e6], [0, 1])
        ax.set_xticks(np.linspace(0, 1e6, 12), [f"{x:.0f}" for x in np.linspace(0, 1e6, 12)])
        ax.plot([0, 1e6], [1, 0], label="a legend over the data")
        ax.legend(loc="center")
        found = figures.overlaps(fig)
        figures.pyplot().close(fig)
    assert "axes 0: x tick labels overlap" in found
    assert "axes 0: its legend lies over its data" in found


def test_a_logged_run_and_a_validation_plot_are_drawn_in_the_style(tmp_path, drawn):
    import csv

    from hw_bridge.cycle_log import plot_run
    from prs3_env.identification.validation import Validation

    path = tmp_path / "run.csv"
    tr = _trace()
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "mode", *[f"q{i}" for i in range(3)], *[f"q_ref{i}" for i in range(3)],
                    *[f"v_applied{i}" for i in range(3)]])
        for k in range(len(tr.t)):
            mode = "run" if 50 <= k < 250 else "stop"
            w.writerow([tr.t[k], mode, *tr.q_measured[k], *tr.q_ref[k], *tr.volts[k]])
    png = plot_run(path)
    v = Validation(tr.t, tr.volts, tr.volts * 1.02, np.full(3, 0.02), 0.02, 0.015)
    v.plot(tmp_path / "validation.png")
    assert [f["overlaps"] for f in drawn] == [[], []]
    assert drawn[0]["reference"] == {"#000000"}
    _check_files(png, drawn[0]["size"])
