"""``gpsguard <subcommand>``: one entry point, each subcommand imported only when chosen.

``gpsguard run`` therefore loads the runtime alone — never torch or matplotlib, which
only the offline tools' subcommands import, and only inside those subcommands.

The conventions every subcommand shares live here: ``--version``; a ``CommandError`` (or a
``ConfigError``) is printed as one line and exits with its sysexits.h code; output cut short
by a closed pipe (``gpsguard … | head``) ends quietly.
"""

from __future__ import annotations

import argparse
import importlib
import os
import select
import sys
from collections.abc import Sequence

from gpsguard.errors import EX_DATAERR, EX_USAGE, CommandError

__all__ = ["EX_DATAERR", "EX_USAGE", "SUBCOMMANDS", "build_parser", "main"]

# name -> (module, one-line help). Each module defines add_arguments(parser) and run(args).
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "run": ("gpsguard.commands.run", "the service: CAN + serial GPS in, alerts and fault log out"),
    "replay": ("gpsguard_tools.commands.replay", "replay a session or a CAN log onto a bus and a GPS port"),
    "score": ("gpsguard_tools.commands.score", "score a bench capture against replay labels"),
    "demo": ("gpsguard_tools.commands.demo", "the daemon on a virtual bus replaying a drive with attacks"),
    "gps-check": ("gpsguard.commands.gps_check", "check an NMEA file, a serial port or gpsd"),
    "faults": ("gpsguard.commands.faults", "list, show and plot fault-log events"),
    "synth": ("gpsguard_tools.commands.synth", "write synthetic drives in HDD format"),
    "train": ("gpsguard_tools.commands.train", "train the displacement MLP (needs torch)"),
    "calibrate": ("gpsguard_tools.commands.calibrate", "thresholds and adaptive state from clean drives"),
    "evaluate": ("gpsguard_tools.commands.evaluate", "the paper's Table 2 protocol with baselines"),
    "ramp-bound": ("gpsguard_tools.commands.ramp_bound", "how early any detector could flag a ramped attack"),
    "defaults": ("gpsguard_tools.commands.defaults", "regenerate the bundled model and calibration"),
    "fixture": ("gpsguard_tools.commands.fixture", "derive the real-capture test fixture from comma2k19"),
    "bench": ("gpsguard_tools.commands.bench", "measure throughput, latency, CPU, memory and training time"),
}

EX_SIGPIPE = 128 + 13
"""What a shell reports for a process ended by SIGPIPE, as ``head`` users expect."""


def _load(name: str) -> object:
    module, _ = SUBCOMMANDS[name]
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("gpsguard_tools", "torch", "matplotlib", "tqdm"):
            sys.exit(f"gpsguard {name}: needs the offline tools ({exc.name} is missing); "
                     "install with: pip install 'gpsguard[tools,train]'")
        raise


class _VersionAction(argparse.Action):
    """``--version``: the package version and the bundled artifacts' ids (loaded only when asked)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 default: str = argparse.SUPPRESS, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:
        from gpsguard.artifacts import version_text

        print(version_text())
        parser.exit()


def build_parser(chosen: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gpsguard", description="GPS spoofing detection: the GPS checked against the "
        "vehicle's own speed and yaw rate.")
    parser.add_argument("--version", action=_VersionAction,
                        help="print the version and the bundled model and calibration ids")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            _load(name).add_arguments(p)  # type: ignore[attr-defined]
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    chosen = next((a for a in args_list if not a.startswith("-")), None)
    if chosen not in SUBCOMMANDS:
        chosen = None
    parser = build_parser(chosen)
    args = parser.parse_args(args_list)
    if args.command is None:
        parser.print_help()
        return EX_USAGE
    try:
        result = _load(args.command).run(args)  # type: ignore[attr-defined]
        sys.stdout.flush()
    except CommandError as exc:
        print(f"gpsguard {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        if not _stdout_is_broken():
            raise
        return EX_SIGPIPE
    return int(result or 0)


def _stdout_is_broken() -> bool:
    """True when stdout's reader has gone (a pipe without readers polls as an error); stdout
    is then pointed at /dev/null so the interpreter's own flush at exit does not complain."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # replaced by a test harness: not a pipe
        return False
    poll = select.poll()
    poll.register(fd, select.POLLOUT)
    if not any(events & select.POLLERR for _, events in poll.poll(0)):
        return False
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)
    return True


if __name__ == "__main__":
    sys.exit(main())
