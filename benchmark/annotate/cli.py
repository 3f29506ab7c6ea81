"""`flycamd annotate CLIP --detector NAME --out DIR`: pre-annotate a clip for review.

Steps: detection pass (resumable, progress bar) -> raw `detections.csv` + `classes.txt`; single-target
track extraction; automatic flags; tracker gap filling; FlyCam CSV `CLIP.csv` (with source, visibility,
flag) and exports `CLIP.otb.txt`, `CLIP.mot.txt`, `CLIP.cvat.xml` in DIR. `--import FILE --format F`
converts an annotation in another format (e.g. edited in CVAT) to the FlyCam CSV instead.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import dataclass
from pathlib import Path

from flycamd.core import Box
from flycamd.errors import DataError, FlycamError

from . import flags as fl
from .detections import PassParams, Progress, read_detections, run_detection_pass
from .evaluate import Comparison, compare, markdown_table
from .formats import Annotation, export, import_file, write_flycam_csv
from .pipeline import AnnotateParams, build_annotation, open_any
from .track import TrackParams, class_at

logger = logging.getLogger(__name__)


@dataclass
class RunResult:
    """What one `annotate` run produced."""

    annotation: Annotation
    csv_path: Path
    comparison: Comparison | None


def parse_box(text: str) -> Box:
    """`x,y,w,h` in pixels -> Box; FlycamError naming the option otherwise."""
    try:
        x, y, w, h = (float(v) for v in text.split(","))
        box = Box(x, y, w, h)
    except ValueError:
        raise FlycamError(f"--init-box {text!r}: expected x,y,w,h in pixels, e.g. 120,80,40,90") from None
    if box.area <= 0:
        raise FlycamError(f"--init-box {text!r}: width and height must be > 0")
    return box


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `flycamd annotate`."""
    parser.add_argument("clip", type=Path, help="video file, image folder or a benchmark clip")
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; a rerun resumes)")
    parser.add_argument("--detector", default="yolox", help="yolox, nanodet, fastestdet, hog (default yolox)")
    parser.add_argument("--res", type=int, metavar="WIDTH", help="detect on frames scaled to this width")
    parser.add_argument("--conf", type=float, default=0.3, help="detector confidence threshold (default 0.3)")
    parser.add_argument("--nms", type=float, default=0.45, help="detector NMS IoU (default 0.45)")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime threads (default 1)")
    parser.add_argument("--chunk", type=int, default=25, help="frames per saved chunk of the detection pass")
    parser.add_argument("--restart", action="store_true", help="discard an earlier detection pass in --out")
    parser.add_argument("--init-box", metavar="x,y,w,h", help="the target's box (pixels) in --init-frame")
    parser.add_argument("--init-frame", type=int, default=1, help="frame of --init-box (1-based, default 1)")
    parser.add_argument("--init-from-gt", action="store_true",
                        help="take the init box from the clip's own ground truth (first visible frame)")
    parser.add_argument("--target-class", help="class name to follow (default: the class of the detection "
                        "under --init-box, else person)")
    parser.add_argument("--tracker", default="csrt", help="tracker for gap filling (default csrt)")
    parser.add_argument("--max-gap", type=int, default=60, help="longest gap (frames) the tracker fills")
    parser.add_argument("--no-fill", action="store_true", help="leave gaps unfilled")
    parser.add_argument("--calibrate", action="store_true",
                        help="map the detector's boxes to the style of --init-box (size ratio and offset)")
    parser.add_argument("--no-appearance", action="store_true",
                        help="choose detections by motion and size only (no colour histogram cue)")
    parser.add_argument("--no-coast", action="store_true",
                        help="do not carry the track through detector gaps with --tracker")
    parser.add_argument("--no-verify", action="store_true",
                        help="skip the independent tracker check of the detector track (flag 'verify')")
    parser.add_argument("--verify-tracker", default="kcf",
                        help="tracker of that check (default kcf: it is re-initialised every frame)")
    parser.add_argument("--compare", action="store_true",
                        help="compare the result with the clip's own ground truth and print the table row")
    parser.add_argument("--import", dest="import_file", type=Path, metavar="FILE",
                        help="convert FILE (see --format) to the FlyCam CSV in --out instead of annotating")
    parser.add_argument("--format", default="cvat", choices=("flycam", "otb", "mot", "cvat"),
                        help="format of --import FILE (default cvat)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _init_box(args: argparse.Namespace, clip) -> tuple[Box | None, int]:
    if args.init_from_gt:
        for i, gt in enumerate(clip.ground_truth, start=1):
            if gt.has_object:
                return gt.box, i
        raise DataError(f"{clip.path}: --init-from-gt: the clip's ground truth has no visible frame")
    if args.init_box:
        if not 1 <= args.init_frame <= clip.n_frames:
            raise FlycamError(f"--init-frame {args.init_frame}: the clip has frames 1..{clip.n_frames}")
        return parse_box(args.init_box), args.init_frame
    return None, 1


def _target_class(args, class_names: list[str], detections, init_box: Box | None, init_frame: int) -> int:
    if args.target_class:
        if args.target_class not in class_names:
            raise FlycamError(f"--target-class {args.target_class!r}: not a class of the detector "
                              f"(e.g. {', '.join(class_names[:5])})")
        return class_names.index(args.target_class)
    if init_box is not None:
        found = class_at(detections[init_frame - 1], init_box)
        if found is not None:
            return found
    return class_names.index("person") if "person" in class_names else 0


def _detect(args: argparse.Namespace, clip) -> tuple[Path, list[str]]:
    from flycamd.detectors import create_detector

    detector = create_detector(args.detector, conf_threshold=args.conf, nms_iou=args.nms, classes=None,
                               threads=args.threads)
    res = args.res if args.res and args.res < clip.width else None
    params = PassParams(clip.name, clip.n_frames, clip.width, clip.height, args.detector, res, args.conf,
                        args.nms)
    progress = None if args.quiet else Progress(clip.n_frames, f"{clip.name} {args.detector}")
    path = run_detection_pass(clip.frames(), params, detector.detect, list(detector.class_names), args.out,
                              chunk=args.chunk, restart=args.restart, progress=progress)
    if progress is not None:
        progress.finish()
    return path, list(detector.class_names)


def run(args: argparse.Namespace) -> RunResult:
    """Do one `annotate` run (also used by benchmark.annotate.evaluate)."""
    if args.chunk < 1 or args.max_gap < 0 or (args.res is not None and args.res < 32):
        raise FlycamError("--chunk must be >= 1, --max-gap >= 0 and --res >= 32")
    clip = open_any(args.clip)
    if args.compare and all(not gt.has_object for gt in clip.ground_truth):  # before the detection pass
        raise DataError(f"{clip.path}: --compare: the clip has no ground truth to compare with")
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / f"{clip.name}.csv"
    detections, target = None, None
    if args.import_file is not None:
        annotation = import_file(args.import_file, args.format, clip.width, clip.height, clip.n_frames)
        annotation.name = clip.name
    else:
        init_box, init_frame = _init_box(args, clip)  # bad options fail before the detection pass
        det_path, class_names = _detect(args, clip)
        detections = read_detections(det_path, clip.width, clip.height, clip.n_frames, class_names)
        target = _target_class(args, class_names, detections, init_box, init_frame)
        from flycamd import trackers

        for name in (args.tracker, args.verify_tracker):
            trackers.get_spec(name)  # unknown name -> FlycamError now, not after the detection pass
        params = AnnotateParams(track=TrackParams(target_class=target), tracker=args.tracker,
                                max_gap_frames=args.max_gap, verify=not args.no_verify,
                                verify_tracker=args.verify_tracker, calibrate=args.calibrate,
                                appearance=not args.no_appearance, coast=not args.no_coast)
        res = args.res if args.res and args.res < clip.width else None
        annotation = build_annotation(clip.name, clip.width, clip.height, detections, params,
                                      None if args.no_fill else clip.frames,
                                      lambda: trackers.create(args.tracker), init_box, init_frame, res,
                                      label=class_names[target] if target < len(class_names) else "object",
                                      make_verifier=lambda: trackers.create(args.verify_tracker))
    write_flycam_csv(annotation, csv_path)
    for fmt, suffix in (("otb", ".otb.txt"), ("mot", ".mot.txt"), ("cvat", ".cvat.xml")):
        export(annotation, fmt, args.out / f"{clip.name}{suffix}")
    comparison = None
    if args.compare or args.init_from_gt:  # (checked above: the ground truth has a visible frame)
        comparison = compare(clip.name, annotation.frames, clip.ground_truth, detections=detections,
                             target_class=target)
    return RunResult(annotation, csv_path, comparison)


def _summary(annotation: Annotation) -> str:
    n = annotation.n_frames
    by_source: dict[str, int] = {}
    for f in annotation.frames:
        key = f.source.value if f.box is not None else "no box"
        by_source[key] = by_source.get(key, 0) + 1
    counts = {flag: sum(flag in f.flags for f in annotation.frames) for flag in fl.ALL_FLAGS}
    flagged = sum(bool(f.flags) for f in annotation.frames)
    return (f"{annotation.name}: {n} frames; " + ", ".join(f"{k} {v}" for k, v in sorted(by_source.items()))
            + f"; flagged {flagged} (" + ", ".join(f"{k} {v}" for k, v in counts.items() if v) + ")")


def main(args: argparse.Namespace) -> int:
    """Entry point of `flycamd annotate`."""
    result = run(args)
    sys.stdout.write(_summary(result.annotation) + "\n")
    sys.stdout.write(f"wrote {result.csv_path} (+ .otb.txt, .mot.txt, .cvat.xml)\n")
    if result.comparison is not None and args.compare:
        sys.stdout.write(markdown_table([result.comparison]) + "\n")
    sys.stdout.write(f"review: flycamd review {args.clip} --annotations {result.csv_path}\n")
    return 0
