"""The `flycamd` command line: one entry point, one module per subcommand.

Subcommand modules are imported only when their command runs, so `flycamd run` never imports the
benchmark or any plotting library. Each module provides `add_arguments(parser)` and `main(args) -> int`.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback

from flycamd import __version__
from flycamd.errors import FlycamError

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "run": ("flycamd.commands.run", "run the onboard tracking daemon"),
    "stop-motion": ("flycamd.commands.stop_motion", "zero rates, release the gimbal (ExecStopPost)"),
    "validate-config": ("flycamd.commands.validate_config", "check a daemon config file"),
    "trackers": ("flycamd.commands.trackers", "list the trackers and whether each is usable here"),
    "models": ("flycamd.commands.models", "list, verify or fetch model files"),
    "benchmark": ("benchmark.cli", "replay annotated clips through trackers and compute metrics"),
    "report": ("benchmark.html_report", "write report.html of a benchmark output folder"),
    "annotate": ("benchmark.annotate.cli", "pre-annotate a clip with a detector"),
    "review": ("benchmark.review.cli", "review and correct annotations in a browser"),
}


def _top_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flycamd",
        description="FlyCam tracking: onboard daemon, tracker benchmark and annotation tools.",
        epilog="commands:\n" + "\n".join(f"  {n:<16} {h}" for n, (_, h) in COMMANDS.items())
        + "\n\nRun `flycamd COMMAND --help` for a command's options.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"flycamd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-v", "--verbose", action="store_true", help="info logging")
    parser.add_argument("command", choices=sorted(COMMANDS), metavar="COMMAND")
    return parser


GLOBAL_FLAGS = {"-v": "verbose", "--verbose": "verbose", "--debug": "debug"}


def _split_global(argv: list[str]) -> tuple[dict[str, bool], list[str]]:
    """Global flags given before the command (`flycamd -v benchmark ...`), and the rest of argv."""
    flags = {"verbose": False, "debug": False}
    i = 0
    while i < len(argv) and argv[i] in GLOBAL_FLAGS:
        flags[GLOBAL_FLAGS[argv[i]]] = True
        i += 1
    return flags, argv[i:]


def build_parser(command: str) -> argparse.ArgumentParser:
    """The argument parser of one subcommand."""
    module_name, help_text = COMMANDS[command]
    module = importlib.import_module(module_name)
    parser = argparse.ArgumentParser(prog=f"flycamd {command}", description=help_text)
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-v", "--verbose", action="store_true", help="info logging")
    module.add_arguments(parser)
    parser.set_defaults(_main=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `flycamd` console script."""
    flags, argv = _split_global(list(sys.argv[1:] if argv is None else argv))
    if not argv or argv[0] not in COMMANDS:
        _top_parser().parse_args(argv[:1] or ["--help"])
        return 2
    args = build_parser(argv[0]).parse_args(argv[1:])
    args.debug = args.debug or flags["debug"]  # -v / --debug work before and after the command
    args.verbose = args.verbose or flags["verbose"]
    level = logging.DEBUG if args.debug else logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args._main(args) or 0)
    except FlycamError as exc:
        if args.debug:  # the traceback, then the same one line and the same exit code
            traceback.print_exc(file=sys.stderr)
        print(f"flycamd {argv[0]}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"flycamd {argv[0]}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
