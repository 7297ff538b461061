"""gpsguard run: the service. CAN + GPS (serial or gpsd) in, alert frames and fault log out.

Start-up loads and checks everything before the daemon is built: the config with its DBC,
model and calibrations (a problem is one line naming the file and key, exit 78), the log and
state folders (exit 73), the CAN bus (exit 69, systemd restarts the unit). A missing GPS is
not fatal: the daemon starts, reports GPS unavailable in STATUS and keeps reopening the port
(or gpsd).
"""

from __future__ import annotations

import argparse
import logging
import signal
from pathlib import Path
from types import FrameType

from gpsguard import __version__
from gpsguard.config import Config, load_config
from gpsguard.config_artifacts import check_writable_dirs
from gpsguard.logsetup import setup_logging

log = logging.getLogger("gpsguard")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, default=Path("/etc/gpsguard/gpsguard.toml"),
                        help="config file (default /etc/gpsguard/gpsguard.toml)")


def startup_line(config: Config) -> str:
    """What the daemon starts with, in one log line: enough to tell two installs apart."""
    artifacts = config.loaded
    files = "; ".join(f"{profile}: model {d.model.identity} ({d.model_path}), calibration sha256 "
                      f"{d.calibration_sha256[:16]} ({d.calibration_path})"
                      for profile, d in artifacts.detectors.items())
    profile = ("auto (chosen from the receiver's first fixes)" if config.detector.auto
               else config.detector.profile)
    return (f"gpsguard {__version__} starting: CAN {config.can.interface}/{config.can.channel}, "
            f"GPS {config.gps.source_name}, mode {config.detector.mode}, profile {profile}, "
            f"{files}")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    check_writable_dirs(config)
    setup_logging(config.log.level)
    from gpsguard.runtime.assemble import build_daemon, input_decoder, open_bus, systemd_environment
    from gpsguard.runtime.can_link import OPEN_ERRORS, open_error
    from gpsguard.runtime.clock import SystemClock

    try:
        bus = open_bus(config, input_decoder(config))
    except OPEN_ERRORS as exc:
        raise open_error(exc, config.can.interface, config.can.channel) from None
    log.info("%s", startup_line(config))
    watchdog, notify_socket = systemd_environment()
    try:
        daemon = build_daemon(config, bus, SystemClock(), watchdog, notify_socket)
    except BaseException:
        bus.shutdown()
        raise

    def stop(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        daemon.stop()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        return daemon.run()
    finally:
        bus.shutdown()
