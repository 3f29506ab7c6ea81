"""`--runs N` end to end: repeats of a seeded tracker are identical, their spread is reported, and a run
that differs from its repeats is flagged."""

from __future__ import annotations

import copy
import json

import pytest

from benchmark import outputs, report
from benchmark.demo import SyntheticClip
from benchmark.runner import BenchmarkConfig, run_benchmark
from flycamd.synthetic import SyntheticScene


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    clip = SyntheticClip(SyntheticScene(320, 180, 40, seed=3), name="syn3")
    config = BenchmarkConfig(trackers=["mil"], out_dir=tmp_path_factory.mktemp("runs"), runs=3, jobs=1)
    res = run_benchmark([clip], config)
    rows = outputs.write_results(config.out_dir, res, outputs.metadata(config, res, [clip]))
    return res, rows, config.out_dir


def test_seeded_repeats_are_identical_and_only_fps_spreads(result) -> None:
    res, rows, out_dir = result
    assert [r["run"] for r in rows] == [1, 2, 3]
    assert len({tuple(map(tuple, (row[1:7] for row in rec["trajectory"]))) for rec in res.records}) == 1
    summary = report.summary_by_tracker(outputs.summary_rows(res, rows))[0]
    assert summary["n_differ"] == 0 and outputs.differing_runs(outputs.summary_rows(res, rows)) == []
    assert summary["sota_std"] == 0.0 and summary["sota_min"] == summary["sota_max"] == rows[0]["sota"]
    assert summary["fps_max"] >= summary["fps_min"] > 0
    doc = json.loads((out_dir / "results.json").read_text())
    assert [r["extra"]["differs_from_repeats"] for r in doc["runs"]] == [False, False, False]


def test_a_run_that_differs_is_flagged_and_spread(result) -> None:
    res, rows, _ = result
    changed = copy.deepcopy(res)
    traj = changed.records[2]["trajectory"]
    scored = next(i for i, r in enumerate(traj) if r[5] == 1)
    traj[scored] = [traj[scored][0], None, None, None, None, 0, None, *traj[scored][7:]]  # one box lost
    rows3 = [dict(r) for r in rows]
    rows3[2]["sota"] = rows[2]["sota"] - 0.3  # the value its record would give (any different one)
    summary_rows = outputs.summary_rows(changed, rows3)
    # runs 1 and 2 agree, run 3 differs from them
    assert [r[report.DIFFERS_KEY] for r in summary_rows] == [False, False, True]
    summary = report.summary_by_tracker(summary_rows)[0]
    assert summary["n_differ"] == 1
    assert summary["sota_max"] - summary["sota_min"] == pytest.approx(0.3)
    assert outputs.differing_runs(summary_rows) == ["syn3@native mil"]
    assert outputs.differs_from_repeats(changed) == [False, False, True]
