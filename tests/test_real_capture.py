"""The daemon on the real Toyota RAV4 capture (comma2k19, MIT): quiet when clean, alerts on attack."""

from __future__ import annotations

from pathlib import Path

import pytest

from gpsguard_tools.demo import ScenarioResult, run_events
from gpsguard_tools.replay_cli import log_events

DATA = Path(__file__).parent / "data"
FIXTURE = DATA / "comma2k19-rav4"
SPEED = 5.0


def toyota_config(channel: str, port: str, out: Path) -> str:
    text = (DATA / "toyota.toml").read_text()
    text = text.replace('channel = "toyota-test"', f'channel = "{channel}"')
    text = text.replace('dbc = "comma2k19-rav4/toyota_subset.dbc"',
                        f'dbc = "{FIXTURE / "toyota_subset.dbc"}"')
    text = text.replace('port = "/dev/null"', f'port = "{port}"')
    return text.replace('"/tmp/gpsguard-toyota-test"', f'"{out}"')


def replay(tmp_path: Path, attack: list[tuple[str, dict[str, float]]]) -> ScenarioResult:
    events, specs, _ = log_events(FIXTURE / "rav4.log", FIXTURE / "rav4.nmea", attack)
    return run_events(tmp_path, SPEED, toyota_config, events, specs, announce=False)


@pytest.mark.slow
def test_the_real_60_s_raise_no_alarm(tmp_path: Path) -> None:
    result = replay(tmp_path, [])
    assert result.facts["epochs"] >= 570
    assert result.capture.onsets() == []
    states = [int(s["STATE"]) for _, s in result.capture.status]
    # starting until the first fixes are judged, then ok
    first_ok = states.index(1)
    assert set(states[:first_ok]) <= {0} and first_ok <= 10, states
    assert set(states[first_ok:]) == {1}, states


@pytest.mark.slow
def test_a_turn_by_turn_attack_on_the_real_drive_is_caught(tmp_path: Path) -> None:
    result = replay(tmp_path, [("turn-by-turn", {"onset": 30.0, "duration": 12.0,
                                                  "magnitude": 45.0})])
    (outcome,) = result.outcomes
    assert outcome.detected_s is not None and outcome.delay_s is not None
    assert outcome.delay_s < 2.0
    assert outcome.type_correct, outcome
    assert result.false_alarms == 0
