"""report.html: hand-computed pieces, and the page in a real headless Chromium with no network."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmark import html_report
from benchmark.cli import write_outputs
from benchmark.demo import SyntheticClip
from benchmark.metrics import METRIC_COLUMNS
from benchmark.runner import NATIVE, BenchmarkConfig, run_benchmark
from flycamd.synthetic import SyntheticScene

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def test_worst_span_is_the_longest_stretch_below_the_threshold():
    iou = [None, 0.5, 0.1, 0.2, None, 0.0, 0.3, 0.1, 0.9, 0.35]
    assert html_report.worst_span(iou, 0.4) == (5, 7)  # frames 6-8; (2, 3) is shorter, (9, 9) too
    assert html_report.worst_span([0.1, 0.1, 0.9, 0.2, 0.2], 0.4) == (0, 1)  # a tie: the first
    assert html_report.worst_span([0.5, None, 0.9], 0.4) is None


def test_colour_scale_follows_the_metric_direction():
    higher = html_report._scale([0.0, 0.5, 1.0, math.nan], "higher")
    lower = html_report._scale([0.0, 0.5, 1.0, math.nan], "lower")
    assert higher == ["hsl(0,65%,82%)", "hsl(60,65%,82%)", "hsl(120,65%,82%)", ""]
    assert lower == ["hsl(120,65%,82%)", "hsl(60,65%,82%)", "hsl(0,65%,82%)", ""]
    assert html_report._scale([1.0, 2.0], "none") == ["", ""]


def _clips() -> list[SyntheticClip]:
    clips = []
    for n, seed, sport in ((40, 5, "ski"), (30, 6, "bike")):
        clip = SyntheticClip(SyntheticScene(320, 180, n, seed=seed), name=f"syn{seed}")
        clip.tags["sport"] = sport
        clips.append(clip)
    return clips


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, list]:
    """A benchmark of two tagged synthetic clips with videos and report.html: (out dir, its jobs)."""
    out = tmp_path_factory.mktemp("report")
    clips = _clips()
    config = BenchmarkConfig(trackers=["kcf", "mosse"], out_dir=out, resolutions=[NATIVE, 160], videos=True)
    result = run_benchmark(clips, config)
    written, _, _ = write_outputs(config, result, clips, report=True)
    assert written[0] == "report.html"
    return out, result.jobs


def test_standalone_report_command_rebuilds_the_same_page(report, tmp_path):
    out, _ = report
    page = (out / "report.html").read_text()
    (out / "report.html").unlink()
    proc = subprocess.run([sys.executable, "-m", "flycamd", "report", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (out / "report.html").read_text() == page  # synthetic clips reopened from their metadata
    bad = subprocess.run([sys.executable, "-m", "flycamd", "report", str(tmp_path)], capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "results.json: not found" in bad.stderr and "Traceback" not in bad.stderr


def test_page_is_self_contained(report):
    out, jobs = report
    page = (out / "report.html").read_text()
    for needle in ("http://", "https://", "<link", "src=\"/", "@import"):
        assert needle not in page.replace('xmlns="http://www.w3.org/2000/svg"', ""), needle
    assert page.count('class="run"') == len(jobs) == 8
    assert page.count('href="videos/') == 8 and all((out / "videos" / f"{j.stem}.mp4").exists() for j in jobs)
    assert "by sport" in page  # the suite tag gives a breakdown


def _non_blank(png: bytes) -> bool:
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    colours = np.unique(image.reshape(-1, 3), axis=0)
    return image.std() > 3 and len(colours) > 4


def _column(page, table: str, index: int) -> list[float]:
    cells = page.locator(f"#{table} tbody tr td:nth-child({index + 1})")
    return [math.nan if v == "" else float(v) for v in (cells.nth(i).get_attribute("data-v")
                                                      for i in range(cells.count()))]


def _ordered(values: list[float], reverse: bool = False) -> bool:
    finite = [v for v in values if not math.isnan(v)]
    nans_last = all(math.isnan(v) for v in values[len(finite):])
    return nans_last and finite == sorted(finite, reverse=reverse)


@pytest.mark.browser
def test_report_in_headless_chromium_offline(report, tmp_path):
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} not installed (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright not installed (.[dev] extra)")
    out, jobs = report
    requests, errors = [], []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        try:
            context = browser.new_context(offline=True, viewport={"width": 1400, "height": 900})
            page = context.new_page()
            page.on("request", lambda r: requests.append(r.url))
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.goto((out / "report.html").as_uri())
            page.wait_for_load_state("load")
            assert not errors, errors
            assert requests == [(out / "report.html").as_uri()]  # nothing else is fetched

            charts = page.locator("svg.chart")
            n_bars = len(html_report.BAR_METRICS)
            assert charts.count() == n_bars + 3 + len(jobs)  # bar grid, 3 curve plots, a timeline per run
            for i in range(charts.count()):
                chart = charts.nth(i)
                chart.scroll_into_view_if_needed()
                assert _non_blank(chart.screenshot()), chart.get_attribute("aria-label")
            curves = page.locator("svg.chart polyline, svg.chart circle")
            assert curves.count() >= 2 * 3  # two trackers' lines (or points) in each curve plot
            thumbs = page.locator(".thumbs img")
            assert thumbs.count() > 0
            assert all(thumbs.nth(i).evaluate("img => img.naturalWidth") == html_report.THUMB_WIDTH
                       for i in range(thumbs.count()))

            # Sorting: a numeric column both ways (NaN last), then a text column.
            sota = 4 + list(METRIC_COLUMNS).index("sota")  # clip, res, tracker, n_runs, metrics...
            header = page.locator("#tbl-clips thead th").nth(sota)
            before = _column(page, "tbl-clips", sota)
            header.click()
            ascending = _column(page, "tbl-clips", sota)
            assert sorted(ascending, key=str) == sorted(before, key=str) and _ordered(ascending)
            header.click()
            assert _ordered(_column(page, "tbl-clips", sota), reverse=True)
            page.locator("#tbl-trackers thead th").nth(0).click()
            names = page.locator("#tbl-trackers tbody tr td:nth-child(1)").all_inner_texts()
            assert names == sorted(names) and set(names) == {"kcf", "mosse"}
        finally:
            browser.close()


def test_report_reopens_a_mot_clip_on_the_object_the_suite_chose(tmp_path):
    """A MOT clip is reopened following the same object id: its timeline and worst span are drawn."""
    seq = tmp_path / "MOT-seq"
    (seq / "img1").mkdir(parents=True)
    rows = []
    for k in range(1, 13):
        frame = np.full((120, 160, 3), 40, np.uint8)
        if k < 12:  # object 2 moves right, then leaves
            cv2.rectangle(frame, (10 + 3 * k, 30), (30 + 3 * k, 60), (0, 200, 255), -1)
            rows.append(f"{k},2,{11 + 3 * k},31,21,31,1,1,1.0")
        cv2.imwrite(str(seq / "img1" / f"{k:06d}.png"), frame)
        rows.append(f"{k},1,101,71,20,20,1,1,1.0")  # object 1, in every frame: what a MOT clip follows
    (seq / "gt").mkdir()
    (seq / "gt" / "gt.txt").write_text("\n".join(rows) + "\n")
    suite = tmp_path / "suite.yaml"
    suite.write_text(f"clips:\n  - path: {seq}\n    object_id: 2\n")
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "flycamd", "benchmark", str(suite), "--trackers", "kcf",
                          "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    proc = subprocess.run([sys.executable, "-m", "flycamd", "report", str(out)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "changed since the benchmark" not in proc.stderr  # object 1 (the default) would hash apart
    page = (out / "report.html").read_text()
    assert page.count('aria-label="IoU timeline"') == 1
    assert '"object_id": 2' in (out / "results.json").read_text()
