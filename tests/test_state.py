"""The adaptive state kept across restarts: atomic, validated, never from another model."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gpsguard.runtime.state import FILE_NAME, AdaptiveState, StateStore

IDENTITY = {"model_identity": "mlp-abc", "calibration_sha256": "f00", "mode": "gpsguard"}


def test_state_round_trips_and_the_file_is_not_world_readable(tmp_path: Path) -> None:
    store = StateStore(tmp_path, IDENTITY)
    assert store.load() is None
    assert store.save(AdaptiveState(120_345, 0.046, 0.025))
    assert StateStore(tmp_path, IDENTITY).load() == AdaptiveState(120_345, 0.046, 0.025)
    assert oct((tmp_path / FILE_NAME).stat().st_mode & 0o777) == "0o640"


def test_a_write_interrupted_before_the_rename_leaves_the_old_state(tmp_path: Path) -> None:
    store = StateStore(tmp_path, IDENTITY)
    store.save(AdaptiveState(100, 0.05, 0.02))
    (tmp_path / FILE_NAME).with_suffix(".tmp").write_text('{"format": "gpsguard-adap')  # torn
    assert store.load() == AdaptiveState(100, 0.05, 0.02)


@pytest.mark.parametrize("change", [
    {"model_identity": "mlp-other"}, {"calibration_sha256": "beef"}, {"mode": "paper"},
    {"n": 1}, {"n": 2.5}, {"mu_m": float("nan")}, {"sigma_m": -0.1}, {"format": "pickle"},
])
def test_a_state_that_does_not_fit_is_ignored(tmp_path: Path, change: dict[str, object],
                                             caplog: pytest.LogCaptureFixture) -> None:
    store = StateStore(tmp_path, IDENTITY)
    store.save(AdaptiveState(100, 0.05, 0.02))
    doc = json.loads((tmp_path / FILE_NAME).read_text())
    doc.update(change)
    (tmp_path / FILE_NAME).write_text(json.dumps(doc))
    assert store.load() is None
    assert "ignoring" in caplog.text


def test_garbage_is_ignored(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    (tmp_path / FILE_NAME).write_bytes(b"\x00\xff not json")
    assert StateStore(tmp_path, IDENTITY).load() is None
    assert "unreadable" in caplog.text


def test_a_refused_write_does_not_raise(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the state folder should be")
    store = StateStore(blocker, IDENTITY)
    assert store.save(AdaptiveState(3, 0.1, 0.1)) is False
    assert store.failures == 1


def test_a_save_is_durable_before_it_replaces_the_old_file(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """What a power cut (not just a kill) needs: data fsync'd, then the rename, then the folder."""
    import os

    from gpsguard.runtime import state

    calls: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        calls.append("fsync folder" if os.path.isdir(f"/proc/self/fd/{fd}") else
                     f"fsync file {os.fstat(fd).st_size} bytes")
        real_fsync(fd)

    def replace(src: str, dst: str) -> None:
        calls.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(state.os, "fsync", fsync)
    monkeypatch.setattr(state.os, "replace", replace)
    StateStore(tmp_path, IDENTITY).save(AdaptiveState(100, 0.05, 0.02))
    size = (tmp_path / FILE_NAME).stat().st_size
    assert calls == [f"fsync file {size} bytes", "rename", "fsync folder"]
