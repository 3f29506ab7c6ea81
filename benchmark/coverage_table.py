"""The coverage summary: per clip and tracker, coverage and absence honesty (OUT/summary_coverage.md)."""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flycamd import fileio

logger = logging.getLogger(__name__)


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return f"{value:.3f}"


def coverage_rows(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run: clip, res, tracker, protocol, coverage, absence honesty; then a mean per tracker."""
    rows = [{"clip": r["clip"], "res": r["res"], "tracker": r["tracker"], "protocol": r["protocol"],
             "coverage": r["metrics"].get("coverage"), "absence": r["metrics"].get("absence")}
            for r in records]
    by_tracker: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        by_tracker.setdefault((row["tracker"], row["protocol"]), []).append(row)
    means = []
    for (tracker, protocol), group in by_tracker.items():
        mean = {"clip": "mean", "res": "", "tracker": tracker, "protocol": protocol}
        for key in ("coverage", "absence"):
            values = [g[key] for g in group if g[key] is not None and not math.isnan(g[key])]
            mean[key] = sum(values) / len(values) if values else math.nan
        means.append(mean)
    return rows + means


def write_coverage_table(out_dir: Path, rows: Sequence[dict[str, Any]], records: Sequence[dict[str, Any]]
                         ) -> str:
    """Write OUT/summary_coverage.md and return it (coverage = visible frames with IoU >= T_iou)."""
    del rows  # the records carry everything
    table = ["| clip | res | tracker | protocol | coverage ↑ | absence honesty ↑ |",
             "|---|---:|---|---|---:|---:|"]
    table += [f"| {r['clip']} | {r['res']} | {r['tracker']} | {r['protocol']} | {_fmt(r['coverage'])} | "
              f"{_fmt(r['absence'])} |" for r in coverage_rows(records)]
    text = "\n".join(table) + "\n"
    fileio.write_atomic_if_changed(Path(out_dir) / "summary_coverage.md", text)
    return text
