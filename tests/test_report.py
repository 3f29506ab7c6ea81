"""Summary tables, plots and the generated metric docs."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark import report
from benchmark.metrics import METRIC_COLUMNS
from benchmark.report import (
    CONSOLE_COLUMNS,
    format_markdown_table,
    summary_by_clip,
    summary_by_tracker,
    write_tables,
)
from flycamd.errors import FlycamError

NAN = math.nan
REPO = Path(__file__).resolve().parent.parent


def row(clip: str, res: object, tracker: str, **metrics: object) -> dict[str, object]:
    """A result row; every metric not given is 0.0."""
    out: dict[str, object] = {
        "clip": clip, "res": res, "tracker": tracker, "protocol": "one-pass", "run": 0,
        "t_iou": 0.4, "t_dist": 0.1,
    }  # fmt: skip
    out.update({c: 0.0 for c in METRIC_COLUMNS})
    out.update(metrics)
    return out


ROWS = [
    row("c1", 1280, "kcf", sota=0.5, precision=NAN, n_frames=10),
    row("c2", 1280, "kcf", sota=0.7, precision=0.4, n_frames=20),
    row("c1", 640, "kcf", sota=0.1, precision=NAN, n_frames=10),
    row("c2", 640, "kcf", sota=0.3, precision=NAN, n_frames=20),
    row("c1", 640, "csrt", sota=0.9, precision=0.8, n_frames=10),
    row("c1", 1280, "csrt", sota=0.6, precision=0.2, n_frames=10),
]


def test_summary_by_tracker_by_hand() -> None:
    got = summary_by_tracker(ROWS)
    # Trackers in order of appearance; resolutions largest first; then the mean over all of them.
    assert [(r["tracker"], r["res"], r["n_runs"]) for r in got] == [
        ("kcf", 1280, 2), ("kcf", 640, 2), ("kcf", "all", 4),
        ("csrt", 1280, 1), ("csrt", 640, 1), ("csrt", "all", 2),
    ]  # fmt: skip
    sota = [r["sota"] for r in got]
    # kcf: (0.5+0.7)/2, (0.1+0.3)/2, (0.5+0.7+0.1+0.3)/4; csrt: 0.6, 0.9, (0.6+0.9)/2
    assert sota == pytest.approx([0.6, 0.2, 0.4, 0.6, 0.9, 0.75])
    precision = [r["precision"] for r in got]
    # NaN ignored: kcf 1280 -> 0.4, kcf 640 all NaN -> NaN, kcf all -> 0.4
    assert precision[0] == pytest.approx(0.4) and math.isnan(precision[1])
    assert precision[2] == pytest.approx(0.4)
    assert precision[3:] == pytest.approx([0.2, 0.8, 0.5])
    assert got[2]["n_frames"] == 15.0  # (10 + 20 + 10 + 20) / 4


def test_summary_reads_csv_strings() -> None:
    # Rows read back from results.csv: every value a string, NaN as an empty field.
    text = [{k: "" if v != v else str(v) for k, v in r.items()} for r in ROWS]  # v != v: NaN
    got = summary_by_tracker(text)
    assert [r["res"] for r in got][:3] == [1280, 640, "all"]
    assert got[0]["sota"] == pytest.approx(0.6) and math.isnan(got[1]["precision"])


def test_native_group_first_then_widths_then_other_names() -> None:
    rows = [row("c", "native", "kcf", sota=0.2), row("c", 640, "kcf", sota=0.4), row("c", "1920", "kcf"),
            row("c", "odd", "kcf")]
    assert [r["res"] for r in summary_by_tracker(rows)] == ["native", 1920, 640, "odd", "all"]


def test_summary_by_clip_by_hand() -> None:
    got = summary_by_clip(ROWS)
    # one row per clip, resolution and tracker (resolutions are not merged)
    assert [(r["clip"], r["res"], r["tracker"], r["n_runs"]) for r in got] == [
        ("c1", 1280, "kcf", 1), ("c1", 640, "kcf", 1), ("c1", 640, "csrt", 1), ("c1", 1280, "csrt", 1),
        ("c2", 1280, "kcf", 1), ("c2", 640, "kcf", 1),
    ]  # fmt: skip
    assert [r["sota"] for r in got] == pytest.approx([0.5, 0.1, 0.9, 0.6, 0.7, 0.3])
    assert math.isnan(got[0]["precision"]) and got[4]["precision"] == pytest.approx(0.4)


def test_a_group_with_fewer_clips_gets_the_native_result_on_the_same_clips() -> None:
    # 640 holds only c2 (c1 is narrower than 640 px); native holds c1 and c2.
    rows = [row("c1", "native", "csrt", sota=0.2), row("c2", "native", "csrt", sota=0.8),
            row("c2", "640", "csrt", sota=0.7)]
    got = summary_by_tracker(rows)
    assert [(r["res"], r["n_clips"], r["n_runs"]) for r in got] == [
        ("native", 2, 2), (640, 1, 1), ("native@640", 1, 1), ("all", 2, 3)]
    assert [r["sota"] for r in got] == pytest.approx([0.5, 0.7, 0.8, 1.7 / 3])
    # the same clip set everywhere: no extra row
    same = [row("c2", "native", "csrt", sota=0.8), row("c2", "640", "csrt", sota=0.7)]
    assert [r["res"] for r in summary_by_tracker(same)] == ["native", 640, "all"]


def test_repeated_runs_report_their_spread_and_the_differing_ones() -> None:
    rows = [row("c1", "native", "mil", run=1, sota=0.4), row("c2", "native", "mil", run=1, sota=0.6),
            row("c1", "native", "mil", run=2, sota=0.1, _differs=True),
            row("c2", "native", "mil", run=2, sota=0.6)]
    got = summary_by_tracker(rows)[0]
    # per run number, the mean over the clips: run 1 0.5, run 2 0.35 -> std 0.075, min 0.35, max 0.5
    assert got["sota"] == pytest.approx(0.425)
    assert (got["sota_std"], got["sota_min"], got["sota_max"]) == pytest.approx((0.075, 0.35, 0.5))
    assert got["recall_std"] == 0.0 and got["n_differ"] == 1
    md = format_markdown_table([got], report.CONSOLE_COLUMNS)
    assert "0.425 ±0.075" in md and md.splitlines()[0].endswith("| n_differ |")
    assert "sota_std" not in summary_by_tracker(rows[:2])[0]  # one run: no spread
    # three equal values whose float mean is not exactly them: std 0, no "±" in the table
    same = [row("c1", "native", "mil", run=r, p20=0.1) for r in (1, 2, 3)]  # numpy: std 1.4e-17
    got = summary_by_tracker(same)[0]
    assert got["p20_std"] == 0.0 and "±" not in format_markdown_table([got], report.CONSOLE_COLUMNS)


def test_summary_long_term_is_the_vot_aggregate_when_runs_carry_their_data() -> None:
    from benchmark.metrics import LongTermData, long_term_aggregate

    a, b = LongTermData((0.9, 0.5), (1.0, 0.4), 2), LongTermData((0.7,), (0.0,), 2)
    rows = [row("c1", "native", "vit", lt_f=0.7, _long_term=a), row("c2", "native", "vit", lt_f=0.0,
                                                                    _long_term=b)]
    got = summary_by_tracker(rows)[0]
    assert (got["lt_pr"], got["lt_re"], got["lt_f"]) == pytest.approx(long_term_aggregate([a, b]))
    assert got["lt_f"] == pytest.approx(0.4)  # not the mean of the runs' own values, 0.35
    rows[1].pop("_long_term")  # rows read back from results.csv: the mean of the runs' values
    assert summary_by_tracker(rows)[0]["lt_f"] == pytest.approx(0.35)


def test_bad_rows_name_the_row_and_key() -> None:
    bad = [row("c", 640, "kcf"), row("c", 640, "kcf", sota="high")]
    with pytest.raises(FlycamError, match=r"result row 2: sota='high' is not a number"):
        summary_by_tracker(bad)
    missing = row("c", 640, "kcf")
    del missing["lt_f"]
    with pytest.raises(FlycamError, match=r"result row 1: missing key 'lt_f'"):
        summary_by_clip([missing])
    with pytest.raises(FlycamError, match=r"missing key 'tracker'"):
        summary_by_tracker([{"res": 640}])


def test_format_markdown_table() -> None:
    rows = [{"tracker": "kcf", "res": 640, "n_runs": 2, "sota": 0.12345, "fpf": NAN, "pt": 1.0}]
    text = format_markdown_table(rows, ["tracker", "res", "n_runs", "sota", "fpf", "pt"])
    assert text.splitlines() == [
        "| tracker | res | n_runs | SOTA ↑ | FPF ↓ | PT |",
        "|---|---|---:|---:|---:|---:|",
        "| kcf | 640 | 2 | 0.123 | – | 1.000 |",
    ]


def test_write_tables(tmp_path: Path) -> None:
    md = write_tables(ROWS, tmp_path / "out")
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == [
        "summary_clip.csv", "summary_clip.md", "summary_tracker.csv", "summary_tracker.md",
    ]  # fmt: skip
    full = (out / "summary_tracker.md").read_text(encoding="utf-8")
    # the Markdown table (and the terminal's) has the key metrics; the CSV has every metric
    assert md == full
    assert md.splitlines()[0].count("|") == len(CONSOLE_COLUMNS) + 1 < 20
    lines = full.splitlines()
    assert "SOTA ↑" in lines[0] and "FPF ↓" in lines[0] and "Coverage ↑" in lines[0]
    assert len(lines) == 2 + 6  # header, separator, 6 summary rows
    assert lines[3].startswith("| kcf | 640 | 2 | 2 |")
    with (out / "summary_tracker.csv").open(newline="", encoding="utf-8") as fh:
        table = list(csv.DictReader(fh))
    assert list(table[0]) == ["tracker", "res", "n_clips", "n_runs", *METRIC_COLUMNS, "n_differ"]
    assert [r["res"] for r in table] == ["1280", "640", "all", "1280", "640", "all"]
    assert float(table[2]["sota"]) == pytest.approx(0.4) and table[1]["precision"] == ""
    with (out / "summary_clip.csv").open(newline="", encoding="utf-8") as fh:
        clip = list(csv.DictReader(fh))
    assert [(r["clip"], r["res"], r["tracker"]) for r in clip][:3] == [
        ("c1", "1280", "kcf"), ("c1", "640", "kcf"), ("c1", "640", "csrt")]
    assert "| c1 | 640 | csrt | 1 |" in (out / "summary_clip.md").read_text(encoding="utf-8")


def test_metrics_doc_is_up_to_date() -> None:
    doc = REPO / "docs" / "metrics.md"
    text = doc.read_text(encoding="utf-8")
    assert report.render_metrics_doc(text) == text, "regenerate: python -m benchmark.report docs/metrics.md"
    for name in METRIC_COLUMNS:
        assert f"| `{name}` |" in text


# --- plots ----------------------------------------------------------------------------------------


def _png(path: Path) -> np.ndarray:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = cv2.imread(str(path))
    assert image is not None
    assert image.std() > 10  # not blank
    return image


def test_plot_metric_grid(tmp_path: Path) -> None:
    from benchmark.plots import GRID_COLUMNS, GRID_METRICS, plot_metric_grid

    path = tmp_path / "metrics.png"
    plot_metric_grid(ROWS, path)
    image = _png(path)
    n_rows = -(-len(GRID_METRICS) // GRID_COLUMNS)
    # figsize (3.2 * 5, 2.6 * rows + 0.6) inches at 100 dpi
    assert image.shape[:2] == (round((2.6 * n_rows + 0.6) * 100), 3.2 * GRID_COLUMNS * 100)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_metric_grid_fps_on_a_log_axis_and_native_on_the_same_clips() -> None:
    from benchmark.plots import GRID_METRICS, metric_grid_figure

    rows = [row("c1", "native", "kcf", fps=1000.0), row("c2", "native", "kcf", fps=900.0),
            row("c2", "640", "kcf", fps=3000.0), row("c1", "native", "csrt", fps=40.0)]
    fig = metric_grid_figure(rows)
    axes = fig.axes
    assert axes[GRID_METRICS.index("fps")].get_yscale() == "log"
    assert axes[GRID_METRICS.index("sota")].get_yscale() == "linear"
    labels = axes[0].get_legend_handles_labels()[1]
    assert labels == ["native", "640 px", "native on the 640 px clips", "mean of all runs"]


def test_plot_curves(tmp_path: Path) -> None:
    from benchmark.plots import plot_curves

    tau, px = np.arange(21) / 20, np.arange(51.0)
    curves = {
        "kcf": {"success": (tau, 1 - tau), "precision": (px, np.minimum(1, px / 40))},
        "csrt": {"success": (tau, (1 - tau) ** 2), "precision": (px, np.minimum(1, px / 25))},
    }
    plot_curves(curves, tmp_path / "success.png", tmp_path / "precision.png")
    for name in ("success.png", "precision.png"):
        assert _png(tmp_path / name).shape[:2] == (480, 640)


def test_plots_without_matplotlib_name_the_extra(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from benchmark import plots

    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # makes the import fail
    with pytest.raises(FlycamError, match=r"pip install 'flycamd\[report\]'"):
        plots.plot_metric_grid(ROWS, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()


def test_plots_reject_empty_input(tmp_path: Path) -> None:
    from benchmark import plots

    with pytest.raises(FlycamError, match="no result rows"):
        plots.plot_metric_grid([], tmp_path / "x.png")
    with pytest.raises(FlycamError, match="no curves"):
        plots.plot_curves({}, tmp_path / "s.png", tmp_path / "p.png")
    with pytest.raises(FlycamError, match="curves of 'kcf' need 'success' and 'precision'"):
        plots.plot_curves({"kcf": {"success": ([0, 1], [1, 0])}}, tmp_path / "s.png", tmp_path / "p.png")


def test_imports_stay_light() -> None:
    # metrics imports no cv2 (pure functions); plots imports matplotlib only when drawing.
    code = (
        "import sys, benchmark.metrics, benchmark.report, benchmark.plots; "
        "print(sorted(m for m in ('cv2', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=REPO)
    assert out.stdout.strip() == "[]"


def test_whole_counts_print_without_decimals() -> None:
    from benchmark.report import _cell

    assert _cell(199.0, "n_frames") == "199"
    assert _cell(155.333333, "n_frames") == "155.333"
    assert _cell(1.0, "sota") == "1.000"
    assert _cell(float("nan"), "tp") == "–"
