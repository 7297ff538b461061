"""gpsguard run: the service. CAN + GPS (serial or gpsd) in, alert frames and fault log out.

A missing CAN interface is fatal (69, systemd restarts the unit); a missing GPS is not: the
daemon starts, reports GPS unavailable in STATUS and keeps reopening the port (or gpsd).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from types import FrameType

from gpsguard.config import EX_CONFIG, ConfigError, load_config
from gpsguard.logsetup import setup_logging

log = logging.getLogger("gpsguard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=Path("/etc/gpsguard/gpsguard.toml"),
                        help="config file (default /etc/gpsguard/gpsguard.toml)")


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.config)
    except ConfigError as exc:
        print(f"gpsguard: {exc}", file=sys.stderr)
        return EX_CONFIG
    setup_logging(config.log.level)
    from gpsguard.runtime.assemble import build_daemon, input_decoder, open_bus, systemd_environment
    from gpsguard.runtime.can_link import OPEN_ERRORS, open_error
    from gpsguard.runtime.clock import SystemClock

    try:
        bus = open_bus(config, input_decoder(config))
    except OPEN_ERRORS as exc:
        raise open_error(exc, config.can.interface, config.can.channel) from None
    watchdog, notify_socket = systemd_environment()
    daemon = build_daemon(config, bus, SystemClock(), watchdog, notify_socket)

    def stop(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        daemon.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        return daemon.run()
    finally:
        bus.shutdown()
