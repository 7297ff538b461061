"""`gpsguard defaults` hands each step every option that step's own command line has."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from gpsguard.artifacts import BUNDLED_PROFILES
from gpsguard_tools.commands import calibrate as calibrate_cmd
from gpsguard_tools.commands import defaults
from gpsguard_tools.commands import synth as synth_cmd
from gpsguard_tools.commands import train as train_cmd


def _dests(command: object) -> set[str]:
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)  # type: ignore[attr-defined]
    return {a.dest for a in parser._actions if a.dest != "help"}


def test_every_step_gets_every_option_of_its_command(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, argparse.Namespace]] = []

    def recorder(name: str) -> object:
        def run(args: argparse.Namespace) -> int:
            calls.append((name, args))
            return 0
        return run

    for name, command in (("synth", synth_cmd), ("train", train_cmd),
                          ("calibrate", calibrate_cmd)):
        monkeypatch.setattr(command, "run", recorder(name))
    assert defaults.run(argparse.Namespace(out_dir=tmp_path, work_dir=tmp_path, epochs=3,
                                           quiet=True)) == 0

    steps = [name for name, _ in calls]
    assert steps == ["synth", "train", "synth", "calibrate"] * len(defaults.PROFILES)
    commands = {"synth": synth_cmd, "train": train_cmd, "calibrate": calibrate_cmd}
    for name, args in calls:
        assert set(vars(args)) == _dests(commands[name]), name
    calibrations = [args for name, args in calls if name == "calibrate"]
    assert [a.target_per_hour for a in calibrations] == [calibrate_cmd.TARGET_PER_HOUR] * 3
    assert [a.out.name for a in calibrations] == [BUNDLED_PROFILES[p][1]
                                                  for p, _, _ in defaults.PROFILES]
    trainings = [args for name, args in calls if name == "train"]
    assert {a.epochs for a in trainings} == {3}
    assert {a.seed for a in trainings} == {0}
    synths = [args for name, args in calls if name == "synth"]
    assert [(a.profile, a.seed, a.sessions) for a in synths[:2]] == [("hdd-like", 100, 11),
                                                                     ("hdd-like", 200, 5)]
