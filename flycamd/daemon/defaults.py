"""The default tracker and detector, chosen by measurement, with a model-free fallback.

`tracker.name: auto` and `detector.name: auto` (the defaults) mean the best pair measured with the
benchmark's pipeline protocol on ../shared/data (README, "Which pair is the default"): NanoTrack + YOLOX,
whose model files `models/manifest.yaml` lists. Where a file is missing, the daemon says so in one line,
with the command that fetches it, and uses the best pair that needs no model file (CSRT + HOG).
A name given explicitly is never replaced: a missing model file then stops the daemon as before.
"""

from __future__ import annotations

import logging

from flycamd.config import replace_path

logger = logging.getLogger(__name__)

AUTO = "auto"
BEST_TRACKER, MODEL_FREE_TRACKER = "nano", "csrt"
BEST_DETECTOR, MODEL_FREE_DETECTOR = "yolox", "hog"


def _choose(kind: str, best: str, fallback: str, missing: list[str]) -> str:
    if not missing:
        return best
    from flycamd.models import fetch_hint

    logger.warning("default %s %s: model file %s not found, using %s; to use %s, %s", kind, best,
                   ", ".join(missing), fallback, best, fetch_hint(missing[0]))
    return fallback


def resolve_auto(cfg):  # noqa: ANN001, ANN201 - DaemonConfig -> DaemonConfig
    """The config with `auto` tracker / detector names replaced by the measured best usable ones."""
    if cfg.tracker.name == AUTO:
        from flycamd import trackers

        missing = trackers.get_spec(BEST_TRACKER).missing_models()
        cfg = replace_path(cfg, "tracker.name", _choose("tracker", BEST_TRACKER, MODEL_FREE_TRACKER, missing))
    if cfg.detector.name == AUTO:
        from flycamd.detectors import get_spec

        missing = get_spec(BEST_DETECTOR).missing_models()
        cfg = replace_path(cfg, "detector.name",
                           _choose("detector", BEST_DETECTOR, MODEL_FREE_DETECTOR, missing))
    return cfg
