"""agents/model_files.py: the one atomic write (and harness.files.write_text_atomic on it), zip members."""

from __future__ import annotations

import json
import os
import stat
import zipfile

import pytest

from agents.model_files import read_metadata, read_zip, replace_atomically, saved_timesteps, write_metadata
from harness.files import write_text_atomic


def _mode_of_a_new_file() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def test_write_text_atomic_replaces_the_file_with_the_umask_s_mode_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "results.json"
    target.write_text("old")
    write_text_atomic(target, "new ü")
    assert target.read_text(encoding="utf-8") == "new ü"
    write_text_atomic(target, b"\x00bytes")
    assert target.read_bytes() == b"\x00bytes"
    assert stat.S_IMODE(target.stat().st_mode) == _mode_of_a_new_file()
    assert os.listdir(tmp_path) == ["results.json"]


def test_the_content_is_flushed_to_disk_before_the_move(tmp_path, monkeypatch):
    target = tmp_path / "a.txt"
    synced: list[bool] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append(target.exists())  # False: flushed before os.replace puts it in place
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    write_text_atomic(target, "x")
    assert synced == [False] and target.read_text() == "x"


def test_a_failing_fill_leaves_the_target_as_it_was_and_no_temporary(tmp_path):
    target = tmp_path / "model.zip"
    target.write_bytes(b"before")

    def fill(tmp):
        tmp.write_bytes(b"half")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        replace_atomically(target, fill, suffix=".zip")
    assert target.read_bytes() == b"before"
    assert os.listdir(tmp_path) == ["model.zip"]


def _sb3_like_zip(path, data: dict) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))


def test_saved_timesteps_reads_the_data_member_and_refuses_what_is_not_a_count(tmp_path):
    good = tmp_path / "m.zip"
    _sb3_like_zip(good, {"num_timesteps": 4096})
    assert saved_timesteps(good) == 4096
    for name, data in (("bool.zip", {"num_timesteps": True}), ("neg.zip", {"num_timesteps": -1})):
        _sb3_like_zip(tmp_path / name, data)
        with pytest.raises(ValueError, match=r"the step count \(num_timesteps\) of .* must be"):
            saved_timesteps(tmp_path / name)
    _sb3_like_zip(tmp_path / "none.zip", {})
    (tmp_path / "text.zip").write_text("not a zip")
    for name in ("none.zip", "text.zip", "missing.zip"):
        with pytest.raises(ValueError, match="is not a Stable-Baselines3 model zip"):
            saved_timesteps(tmp_path / name)


def test_write_metadata_adds_one_member_and_keeps_the_others(tmp_path):
    path = tmp_path / "m.zip"
    _sb3_like_zip(path, {"num_timesteps": 1})
    with pytest.raises(ValueError, match=r"has no omr_gym\.json"):
        read_metadata(path)
    write_metadata(path, {"guard": True})
    write_metadata(path, {"guard": False, "observation": "errors"})
    assert read_metadata(path) == {"guard": False, "observation": "errors"}
    assert read_zip(path)[0] == {"num_timesteps": 1}
    assert sorted(zipfile.ZipFile(path).namelist()) == ["data", "omr_gym.json"]
    assert os.listdir(tmp_path) == ["m.zip"]
