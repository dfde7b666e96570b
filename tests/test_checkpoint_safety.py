"""Safe loading: truncated, foreign or unsafe files give a clear error, not a deep torch traceback."""

from __future__ import annotations

import pickle

import pytest
import torch

from nnmpc.predictors.checkpoint import (
    CheckpointMismatchError,
    CheckpointNotFoundError,
    default_checkpoint_path,
    load_checkpoint,
)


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


def test_a_directory_is_refused_as_a_directory(tmp_path):
    with pytest.raises(CheckpointNotFoundError, match="is a directory"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize("missing", ["robot", "model", "state_dict"])
def test_a_checkpoint_without_a_required_entry_names_it(tmp_path, missing):
    ckpt = torch.load(default_checkpoint_path(), weights_only=True)
    del ckpt[missing]
    path = tmp_path / "incomplete.pt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointMismatchError, match=f"lacks '{missing}'"):
        load_checkpoint(path)


def test_a_model_entry_without_its_shape_names_what_is_missing(tmp_path):
    ckpt = torch.load(default_checkpoint_path(), weights_only=True)
    del ckpt["model"]["hidden"]
    path = tmp_path / "nohidden.pt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointMismatchError, match="'model' lacks 'hidden'"):
        load_checkpoint(path)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_weights_are_refused(tmp_path, bad):
    ckpt = torch.load(default_checkpoint_path(), weights_only=True)
    ckpt["state_dict"]["W1"][0, 0, 0] = bad
    ckpt["state_dict"]["w_out"][0, 0, 1] = bad
    path = tmp_path / "poisoned.pt"
    torch.save(ckpt, path)
    with pytest.raises(CheckpointMismatchError, match=r"non-finite weights in W1 \(1 of \d+ values\), w_out"):
        load_checkpoint(path)


def test_checkpoint_errors_are_user_errors():
    from nnmpc.errors import UserError

    assert issubclass(CheckpointMismatchError, UserError) and issubclass(CheckpointNotFoundError, UserError)
