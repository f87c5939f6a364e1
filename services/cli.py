"""The ``terrain`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from pipeline import PipelineError
from schemas.errors import SchemaError
from services.io.recording import RecordingError
from services.runtime.supervisor import ServiceFailed

log = logging.getLogger("terrain")


def build_parser() -> argparse.ArgumentParser:
    """The ``terrain`` argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="terrain",
        description="Vision-based terrain classification and classifier fusion for planetary rovers "
        "(after Halatci, MIT 2006).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in _commands():
        register(sub)
    return parser


def _commands() -> list:
    from services.commands import demo, service
    from services.commands.bench import bench, overload
    from services.commands.eval import eval_all, evaluate, stereo_eval
    from services.commands.results import export_map, regress
    from services.commands.tools import certs, info, pds_info, synth, train
    from services.io import calibration as calibrate
    from services.io import importers, recover
    from services.nodes import capture
    service_cmd = service

    return [
        demo.add_parser,
        service_cmd.add_parser,
        evaluate.add_parser,
        eval_all.add_parser,
        regress.add_parser,
        export_map.add_parser,
        bench.add_parser,
        capture.add_parser,
        calibrate.add_parser,
        synth.add_parser,
        train.add_parser,
        info.add_parser,
        recover.add_parser,
        overload.add_parser,
        importers.add_parser,
        stereo_eval.add_parser,
        pds_info.add_parser,
        certs.add_parser,
    ]


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``terrain``; returns the process exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2), format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:  # bad input, not a bug: one line naming the file/key, no traceback (DESIGN §7)
        print(f"terrain {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `terrain info x | head`: the reader went away
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"terrain {args.command}: interrupted", file=sys.stderr)
        return 130


USER_ERRORS = (PipelineError, SchemaError, RecordingError, ServiceFailed, ValueError, OSError)
"""What ``main`` reports as a one-line error with exit status 2: bad recordings, configs, bundles, paths. Anything
else is a bug and keeps its traceback."""


def one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (some libraries put newlines in theirs)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return text


if __name__ == "__main__":
    sys.exit(main())
