"""Safe loading: truncated, foreign or unsafe files give a clear error, not a deep torch traceback."""

from __future__ import annotations

import pickle

import pytest
import torch

from nnmpc.predictors.checkpoint import CheckpointMismatchError, default_checkpoint_path, load_checkpoint


def test_truncated_checkpoint(tmp_path):
    data = default_checkpoint_path().read_bytes()
    bad = tmp_path / "truncated.pt"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointMismatchError, match="truncated.pt is not a readable nnmpc checkpoint"):
        load_checkpoint(bad)


def test_foreign_files(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("this is not a checkpoint\n")
    with pytest.raises(CheckpointMismatchError, match="not a readable nnmpc checkpoint"):
        load_checkpoint(text)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)  # a valid torch file of something else
    with pytest.raises(CheckpointMismatchError, match="not a joint-predictor checkpoint"):
        load_checkpoint(other)


class _Payload:
    def __reduce__(self):
        return (print, ("executed",))


def test_pickled_objects_are_refused_not_executed(tmp_path, capsys):
    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as f:
        pickle.dump({"format": _Payload()}, f)
    with pytest.raises(CheckpointMismatchError, match="not weights-only"):
        load_checkpoint(evil)
    assert "executed" not in capsys.readouterr().out


def test_missing_file_is_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
