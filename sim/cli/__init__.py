"""The ``rlpf-dock`` command line.

Each subcommand is a module of this package with ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so a broken or slow
import of one never affects the others. Errors caused by the user's input
(:class:`models.errors.RlpfDockError`), unwritable outputs and a full disk (``OSError``) are
printed on stderr, without a traceback (``--debug`` shows it), and give exit status 2; so do
bad arguments and no arguments at all (the usage on stderr). A reader that goes away
(``rlpf-dock ... | head -1``) ends the command quietly with status 141 (128 + SIGPIPE).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from models.errors import RlpfDockError

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "scenario": ("sim.cli.scenario", "list and show the scenario catalogue"),
    "scan": ("sim.cli.scan", "simulate one laser scan of a scenario"),
    "render": ("sim.cli.render", "render a camera image of a scenario"),
    "detect": ("sim.cli.detect", "find pallets in scan files (RLPF)"),
    "plan": ("sim.cli.plan", "plan a docking manoeuvre and export the steer profile"),
    "simulate": ("sim.cli.simulate", "closed-loop docking simulation"),
    "tune": ("sim.cli.tune", "tune the docking controller in Meshcat"),
    "campaign": ("sim.cli.campaign", "run a campaign of scenarios"),
    "bench": ("sim.cli.bench", "benchmarks that print their figures"),
    "export": ("sim.cli.export", "export steer profiles"),
    "calibrate": ("sim.cli.calibrate", "LRF-camera calibration from checkerboard captures"),
}


def seed_arg(text: str) -> int:
    """argparse type of a seed: an integer in [0, 2**63)."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed must be an integer >= 0, got {text!r}") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"a seed must be an integer in [0, 2**63), got {v}")
    return v


def _load(name: str):
    module, _ = SUBCOMMANDS[name]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name == module:
            return None
        raise


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rlpf-dock", description="RLPF pallet finding and forklift docking.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_) in SUBCOMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name, help=help_, add_help=False)
            continue
        mod = _load(name)
        p = sub.add_parser(name, help=help_ if mod else f"{help_} (not built yet)")
        if mod is not None:
            mod.add_arguments(p)
    return parser


EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE, what a shell reports for a writer killed by SIGPIPE


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    try:
        return _main(argv, debug)
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_BROKEN_PIPE
    except KeyboardInterrupt:
        print("rlpf-dock: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str], debug: bool) -> int:
    only = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    parser = build_parser(only)
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error (anywhere on the command line)")
    if not argv:
        parser.print_usage(sys.stderr)
        print("rlpf-dock: error: a command is required (rlpf-dock --help lists them)",
              file=sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse has printed the usage and the error (or --help)
        return e.code if isinstance(e.code, int) else 2
    if args.command is None:
        parser.print_usage(sys.stderr)
        return 2
    mod = _load(args.command)
    if mod is None:
        print(f"rlpf-dock: '{args.command}' is not built yet", file=sys.stderr)
        return 2
    try:
        code = int(mod.run(args) or 0)
        sys.stdout.flush()  # a full disk (> /dev/full) fails here, not at exit
        return code
    except BrokenPipeError:
        raise
    except (RlpfDockError, OSError) as e:
        if debug:
            raise
        print(f"rlpf-dock {args.command}: error: {_describe(e)}", file=sys.stderr)
        return 2


def _describe(e: Exception) -> str:
    """The message of a user's error; for an OSError, the file and the system's reason."""
    # OSErrors that reach here come from files written or read by code that does not go
    # through models.files (e.g. matplotlib, a subcommand's own writer)
    if isinstance(e, RlpfDockError) or not isinstance(e, OSError):
        return str(e)
    if e.filename is None:  # no file named: writing the standard output failed
        _quiet_stdout()
        return f"cannot write the standard output: {e.strerror or e}"
    return f"{e.filename}: {e.strerror or e}"


def _quiet_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's last flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout already closed or not a file
        pass


if __name__ == "__main__":
    sys.exit(main())
