"""matplotlib figures (`depthnet.plots`): the expected axes, both formats at the set DPI, the
fixed style, and matplotlib kept out of the deployment imports."""

import logging
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from depthnet import plots
from depthnet.calibration import fit_linear_correction

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("matplotlib")


def _samples(n=2, h=24, w=32):
    rng = np.random.default_rng(0)
    gt = np.tile(np.linspace(0.5, 8.0, w), (h, 1))
    gt[:4, :4] = 0.0  # hole
    return [(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), gt, gt * 1.05 + 0.01 * i) for i in range(n)]


def _assert_saved(stem: Path, dpi: int = plots.DPI):
    from PIL import Image

    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-" and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with Image.open(png) as img:
        assert img.info["dpi"] == pytest.approx((dpi, dpi), abs=0.5)
        width_in = img.size[0] / dpi
    assert width_in <= plots.COLUMN_WIDTH_IN + 0.1  # one column wide (tight bbox trims, never widens)


def test_importing_the_deployment_modules_does_not_import_matplotlib():
    child = textwrap.dedent(
        """
        import sys
        import depthnet.plots, depthnet.viz, depthnet.calibration, depthnet.station.cli
        print("matplotlib" in sys.modules)
        """
    )
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    )
    out = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_missing_matplotlib_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(plots.PlotsUnavailableError, match=r"depthnet\[plots\]"):
        plots.qualitative_figure(_samples(1), 10.0)
    with pytest.raises(ImportError):  # an ImportError, for code that catches that
        plots.require_matplotlib()
    res = plots.error_vs_distance([np.ones((2, 2))], [np.ones((2, 2))], bins=2)  # no figure: no matplotlib
    assert res["count"][0] == 4


def test_qualitative_figure_axes_colour_bars_and_formats(tmp_path):
    fig = plots.qualitative_figure(_samples(2), 10.0, tmp_path / "q", max_error=0.5)
    images = [ax for ax in fig.axes if ax.images]
    bars = [ax for ax in fig.axes if ax.get_label().startswith("colour bar")]
    assert len(images) == 2 * 4 and len(bars) == 2
    assert [ax.get_title() for ax in images[:4]] == ["RGB", "ground truth", "prediction", "abs error"]
    assert all(ax.get_title() == "" for ax in images[4:])  # titles on the first row only
    assert [b.get_xlabel() for b in bars] == ["depth (m)", "abs error (m)"]
    assert bars[0].get_xlim() == pytest.approx((0, 10.0)) and bars[1].get_xlim() == pytest.approx((0, 0.5))
    gt_image, pred_image = images[1].images[0], images[2].images[0]
    assert gt_image.norm is pred_image.norm and (gt_image.norm.vmin, gt_image.norm.vmax) == (0.0, 10.0)
    assert gt_image.get_array().mask[:4, :4].all() and not gt_image.get_array().mask[10:, 10:].any()
    assert images[3].images[0].get_array().mask[:4, :4].all()  # no error where the GT is a hole
    assert fig.get_size_inches()[0] == pytest.approx(plots.COLUMN_WIDTH_IN)
    _assert_saved(tmp_path / "q")


def test_error_vs_distance_figure_has_counts_panel(tmp_path):
    gt = np.tile(np.linspace(1.0, 9.0, 10), (8, 1))
    res = plots.error_vs_distance(
        [gt * 1.1], [gt], bins=[0.0, 5.0, 10.0], out_path=tmp_path / "err.png", dpi=150
    )
    _assert_saved(tmp_path / "err", dpi=150)
    fig = plots.error_vs_distance_figure(res)
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["abs rel", "RMSE (m)", "pixels per bin"]
    assert axes[-1].get_xlabel() == "ground-truth depth (m)"
    heights = [[p.get_height() for p in ax.patches] for ax in axes]
    assert heights[0] == pytest.approx(res["abs_rel"]) and heights[1] == pytest.approx(res["rmse"])
    assert heights[2] == res["count"] == [40, 40]
    assert [p.get_x() for p in axes[2].patches] == [0.0, 5.0]


def test_sensitivity_figure_grouped_bars(tmp_path):
    rows = [
        {
            "scenario": s,
            "params": {},
            "metrics": {"abs_rel": 0.1 + k, "rmse": 0.4 + k, "d1": 0.9 - k},
            "distance_errors": {"17pt": {"are": 0.1 + k}, "d_min": {"are": None if k else 0.2}},
        }
        for k, s in zip((0.0, 0.05, 0.1), ("normal", "blur", "occlusion"))
    ]
    fig = plots.sensitivity_figure(rows, tmp_path / "sens")
    _assert_saved(tmp_path / "sens")
    metrics_ax, are_ax = fig.axes
    assert [t.get_text() for t in metrics_ax.get_xticklabels()] == ["normal", "blur", "occlusion"]
    assert [t.get_text() for t in metrics_ax.get_legend().get_texts()] == [
        "abs rel",
        "RMSE (m)",
        r"$\delta_1$",
    ]
    assert len(metrics_ax.patches) == 3 * 3
    rmse_bars = metrics_ax.containers[1]
    assert [b.get_height() for b in rmse_bars] == pytest.approx([0.4, 0.45, 0.5])
    assert are_ax.get_ylabel() == "distance ARE (%)"
    assert [b.get_height() for b in are_ax.containers[0]] == pytest.approx([10.0, 15.0, 20.0])
    assert [t.get_text() for t in are_ax.get_legend().get_texts()] == ["17pt", "d_min"]
    only_metrics = plots.sensitivity_figure(
        [{k: v for k, v in r.items() if k != "distance_errors"} for r in rows]
    )
    assert len(only_metrics.axes) == 1


def test_static_targets_figure_are_and_cv_per_distance(tmp_path):
    from depthnet.distance import static_target_table

    records = [{"true_distance": d, "estimate": d * f} for d in (3.0, 1.0, 2.0) for f in (1.05, 1.1, 0.95)]
    rows, _ = static_target_table(records)
    fig = plots.static_targets_figure(rows, tmp_path / "st")
    _assert_saved(tmp_path / "st")
    ax_are, ax_cv = fig.axes
    (are_line,) = [line for line in ax_are.get_lines() if line.get_marker() == "o"]
    assert list(are_line.get_xdata()) == pytest.approx([1.0, 2.0, 3.0])
    assert list(are_line.get_ydata()) == pytest.approx([100 * r["are"] for r in rows[:3]])
    pooled = [line for line in ax_are.get_lines() if line.get_linestyle() == "--"]
    assert len(pooled) == 1 and pooled[0].get_ydata()[0] == pytest.approx(100 * rows[-1]["are"])
    assert ax_cv.get_lines()[0].get_ydata() == pytest.approx([r["cv_estimate"] for r in rows[:3]])
    assert ax_cv.get_xlabel() == "true distance (m)" and ax_are.get_ylabel() == "ARE (%)"


def test_calibration_figure_fit_line_and_residuals(tmp_path):
    rng = np.random.default_rng(0)
    x = np.linspace(1.0, 6.0, 20)
    y = 0.5 + 0.9 * x + rng.normal(0, 0.02, x.size)
    y[4] += 2.0  # an outlier the robust fit down-weights
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = fit_linear_correction(x, y, robust=True)
    fig = plots.calibration_figure(result, tmp_path / "fit")
    _assert_saved(tmp_path / "fit")
    ax_fit, ax_res = fig.axes
    fit_line = next(line for line in ax_fit.get_lines() if line.get_label().startswith("$D_c$"))
    xs, ys = fit_line.get_data()
    assert ys == pytest.approx(result.c_o + result.c_s * np.asarray(xs))
    points = np.vstack([c.get_offsets() for c in ax_fit.collections])
    assert len(points) == 20 and sorted(points[:, 1]) == pytest.approx(sorted(y))
    residuals = np.vstack([c.get_offsets() for c in ax_res.collections])[:, 1]
    assert sorted(residuals) == pytest.approx(sorted(y - (result.c_o + result.c_s * x)))
    assert len(ax_fit.collections) == 2  # full-weight and down-weighted pairs
    assert ax_res.get_ylabel() == "residual (m)" and ax_res.get_xlabel() == "predicted distance D (m)"


def test_calibration_cli_plot_and_log(tmp_path, capsys):
    from depthnet.calibration import main

    x = np.linspace(1.0, 5.0, 12)
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("predicted,measured\n" + "".join(f"{p},{0.2 + 1.1 * p}\n" for p in x))
    out = tmp_path / "calib" / "room.yaml"
    assert (
        main(["fit", "--pairs", str(pairs), "--out", str(out), "--plot", str(tmp_path / "fig" / "fit.png")])
        == 0
    )
    _assert_saved(tmp_path / "fig" / "fit")
    console = capsys.readouterr().out
    log = (tmp_path / "calib" / "room.log").read_text()
    for line in console.strip().splitlines():
        assert line in log  # the log holds what the console showed
    assert "c_s = +1.1000" in log and "fit.pdf" in log


def test_save_figure_formats_and_style(tmp_path):
    fig = plots.static_targets_figure(
        [{"target": "1 m", "true_distance": 1.0, "are": 0.1, "cv_estimate": 2.0}]
    )
    written = plots.save_figure(fig, tmp_path / "a.b" / "fig.pdf", formats=("png", "pdf", "svg"), dpi=100)
    assert [p.name for p in written] == ["fig.png", "fig.pdf", "fig.svg"]
    _assert_saved(tmp_path / "a.b" / "fig", dpi=100)
    again = plots.save_figure(fig, tmp_path / "a.b" / "fig2")
    pdf1, pdf2 = (tmp_path / "a.b" / "fig.pdf").read_bytes(), again[1].read_bytes()
    assert b"CreationDate" not in pdf1 and pdf1 == pdf2  # reproducible PDF
    ax = fig.axes[0]
    assert ax.yaxis.label.get_fontsize() == plots.STYLE["axes.labelsize"]
    assert ax.get_yticklabels()[0].get_fontsize() == plots.STYLE["ytick.labelsize"]
    assert fig.axes[1].get_xticklabels()[0].get_fontsize() == plots.STYLE["xtick.labelsize"]


def test_saving_a_pdf_keeps_the_font_subsetter_quiet(tmp_path, caplog):
    """matplotlib's PDF backend subsets fonts with fontTools, which logs every table at INFO:
    with a root logger at INFO (hydra's default) that would flood the console."""
    fig = plots.calibration_figure(fit_linear_correction([1.0, 2.0, 3.0], [1.1, 2.0, 3.2]))
    with caplog.at_level("INFO"):
        plots.save_figure(fig, tmp_path / "fit", formats=("pdf",))
    assert not [r for r in caplog.records if r.name.startswith("fontTools")]
    assert logging.getLogger("fontTools").level == logging.NOTSET  # restored
