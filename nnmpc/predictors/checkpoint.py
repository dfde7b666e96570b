"""Checkpoints of the pretrained joint predictor (docs/model.md#joint-predictors): save, load, the packaged default.

A checkpoint is a plain ``dict`` of tensors and Python values, loadable with
``torch.load(weights_only=True)``:

- ``format``: ``"nnmpc.joint_mlp/1"``;
- ``model``: constructor arguments (``n_joints``, ``hidden``, ``target``, ``inputs``; a checkpoint
  without ``inputs`` predates the option and has the paper's inputs);
- ``state_dict``: ``W1``, ``b1``, ``w_out`` (one instance) and the input-scaling buffers;
- ``robot``: the signature of the robot and sampling it was trained for (:func:`robot_signature`:
  geometry digest, masses, friction, limits, sample time and the actuator: the DC motors' gear
  ratios and constants, any other actuator's ``constants()``);
- ``config``: the training config (plain containers); ``metrics``: validation errors;
- ``versions``: library versions at training time.

:func:`load_checkpoint` refuses a file that is not such a checkpoint (a directory, a truncated or
foreign file, a dict without ``model`` or ``robot``, non-finite weights), or whose robot
signature, model options (``hidden``, ``target``, ``inputs``) or tensor shapes do not match what
the caller asks for, with a :class:`CheckpointMismatchError` naming what is missing or differs
(:class:`CheckpointNotFoundError` for a path with no file).

Checkpoints ship in ``nnmpc/predictors/checkpoints/``, one per packaged robot, named after the
robot (its description's name): ``paper4dof.pt`` (T = 0.5 s), ``panda.pt`` and ``ur5.pt``
(T = 0.1 s), plus ``paper4dof_paper_inputs.pt`` (the paper's 9 inputs). ``model=learned`` with
``model.checkpoint=null`` takes the robot's own (:func:`robot_checkpoint_path`) and refuses a robot
that has none. A bare file name that is not an existing path is looked up there, so
``model.checkpoint=paper4dof_paper_inputs.pt`` selects the latter.
"""

from __future__ import annotations

import hashlib
import io
import platform
from dataclasses import asdict
from importlib import metadata, resources
from pathlib import Path
from typing import Any

import torch

from nnmpc.errors import UserError
from nnmpc.io import atomic_write_bytes
from nnmpc.predictors.joint_mlp import INPUTS, JointMLPPredictor

FORMAT = "nnmpc.joint_mlp/1"
DEFAULT_NAME = "paper4dof.pt"
PAPER_INPUTS_NAME = "paper4dof_paper_inputs.pt"
REGENERATE = {
    DEFAULT_NAME: "python -m train.pretrain "
    "output.checkpoint=nnmpc/predictors/checkpoints/paper4dof.pt",
    PAPER_INPUTS_NAME: "python -m train.pretrain model.inputs=paper "
    "output.checkpoint=nnmpc/predictors/checkpoints/paper4dof_paper_inputs.pt",
    "panda.pt": "python -m train.pretrain robot=panda output.checkpoint=nnmpc/predictors/checkpoints/panda.pt",
    "ur5.pt": "python -m train.pretrain robot=ur5 output.checkpoint=nnmpc/predictors/checkpoints/ur5.pt",
}


class CheckpointMismatchError(UserError, ValueError):
    """The checkpoint is unreadable, incomplete or non-finite, or does not fit the robot, sampling
    or model shape asked for."""


class CheckpointNotFoundError(UserError, FileNotFoundError):
    """No checkpoint file at the path given (nothing there, or a directory)."""


REQUIRED_KEYS = ("format", "model", "state_dict", "robot")
"""Entries every joint-predictor checkpoint has."""
REQUIRED_MODEL_KEYS = ("n_joints", "hidden", "target")


def packaged_checkpoint_path(name: str) -> Path:
    """A checkpoint shipped in the package (``nnmpc/predictors/checkpoints/<name>``)."""
    return Path(str(resources.files("nnmpc.predictors") / "checkpoints" / name))


def default_checkpoint_path() -> Path:
    """The packaged default checkpoint for the paper robot at T = 0.5 s."""
    return packaged_checkpoint_path(DEFAULT_NAME)


def robot_checkpoint_path(robot: Any) -> Path:
    """The packaged checkpoint of ``robot`` (an :class:`~nnmpc.robot.ActuatedArm`):
    ``checkpoints/<description name>.pt``, e.g. ``panda.pt``.

    Raises:
        CheckpointNotFoundError: the robot has none (a robot nnmpc does not ship), with how to
            make one and where to point ``model.checkpoint``.
    """
    name = f"{robot.description.name}.pt"
    path = packaged_checkpoint_path(name)
    if not path.is_file():
        how = REGENERATE.get(name, "nnmpc-pretrain robot=<your robot config> output.checkpoint=<path>")
        raise CheckpointNotFoundError(
            f"no packaged joint-predictor checkpoint for robot {robot.description.name!r} "
            f"(looked for {path}); train one with `{how}` and pass model.checkpoint=<path>"
        )
    return path


def resolve_checkpoint_path(path: str | Path) -> Path:
    """``path`` itself if it exists or names a folder; else a bare file name is looked up among
    the packaged checkpoints (``"paper4dof_paper_inputs.pt"``)."""
    p = Path(path)
    if not p.exists() and p.name == str(path):
        packaged = packaged_checkpoint_path(p.name)
        if packaged.exists():
            return packaged
    return p


def _floats(x: Any) -> list[float]:
    return [float(v) for v in torch.as_tensor(x, dtype=torch.float64).reshape(-1).tolist()]


def actuator_signature(robot: Any) -> dict[str, Any]:
    """The actuator's part of :func:`robot_signature`.

    DC-motor arms keep the fields the packaged paper checkpoints were written with
    (``gear_ratios``, ``motors``, ``v_max``); any other actuator (a torque source, a user class) is
    described by its own constants (``actuator``: ``robot.actuator.constants()``: type, bounds,
    armature, ...)."""
    constants = robot.actuator.constants()
    if constants.get("type") == "dc_motor":
        return {
            "gear_ratios": _floats(robot.gear_ratio),
            "motors": {k: [float(v) for v in vals] for k, vals in asdict(robot.motors).items()},
            "v_max": float(robot.v_max),
        }
    return {"actuator": _plain_constants(constants)}


def _plain_constants(value: Any) -> Any:
    """Actuator constants as JSON-like values (floats, lists, str), the form checkpoints store."""
    if isinstance(value, dict):
        return {str(k): _plain_constants(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain_constants(v) for v in value]
    if isinstance(value, torch.Tensor):
        return _floats(value)
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, (int, float)):
        return float(value)
    return str(value)


def robot_signature(robot: Any, sample_time: float) -> dict[str, Any]:
    """What a joint predictor depends on: the nominal robot and the sample period.

    ``robot`` is a :class:`nnmpc.robot.ActuatedArm`. Geometry and inertia enter through a digest
    of the description's joint origins, axes, centres of mass and inertias (rounded to 1e-9); the
    actuator through :func:`actuator_signature`.
    """
    d = robot.description
    geo = torch.cat(
        [
            t.detach().to(torch.float64).reshape(-1)
            for t in (d.base, d.joint_origins, d.axes, d.tool, d.coms, d.inertias)
        ]
    )
    digest = hashlib.sha256(torch.round(geo * 1e9).to(torch.int64).numpy().tobytes()).hexdigest()
    return {
        "name": str(d.name),
        "joint_names": list(d.joint_names),
        "n_joints": int(d.n_joints),
        "link_masses": _floats(robot.link_masses),
        **actuator_signature(robot),
        "viscous_friction": _floats(robot.viscous_friction),
        "coulomb_friction": _floats(robot.coulomb_friction),
        "joint_lower": _floats(d.lower),
        "joint_upper": _floats(d.upper),
        "geometry_sha256": digest,
        "sample_time": float(sample_time),
    }


def _same(a: Any, b: Any, rtol: float = 1e-9) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k], rtol) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y, rtol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        try:
            fa, fb = float(a), float(b)
        except (TypeError, ValueError):
            return False
        return abs(fa - fb) <= rtol * max(abs(fa), abs(fb), 1.0)
    return bool(a == b)


def signature_differences(expected: dict[str, Any], found: dict[str, Any]) -> list[str]:
    """Human-readable list of the fields in which two robot signatures differ."""
    out = []
    for key in sorted(set(expected) | set(found)):
        if key not in found:
            out.append(f"{key}: missing in checkpoint")
        elif key not in expected:
            out.append(f"{key}: unexpected in checkpoint")
        elif not _same(expected[key], found[key]):
            out.append(f"{key}: checkpoint has {found[key]!r}, expected {expected[key]!r}")
    return out


def library_versions() -> dict[str, str]:
    """Versions of Python and the libraries a checkpoint depends on."""
    out = {"python": platform.python_version(), "torch": str(torch.__version__)}
    for pkg in ("nnmpc", "numpy", "pytorch-kinematics", "hydra-core"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def save_checkpoint(
    path: str | Path,
    model: JointMLPPredictor,
    robot_sig: dict[str, Any],
    config: dict[str, Any] | None = None,
    metrics: dict[str, Any] | None = None,
) -> Path:
    """Write ``model`` (its first instance) atomically (temporary file + ``os.replace``)."""
    sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    sd["w_out"] = sd["w_out"][:1].clone()
    ckpt = {
        "format": FORMAT,
        "model": {
            "n_joints": model.n_joints,
            "hidden": model.hidden,
            "target": model.target,
            "inputs": model.inputs,
        },
        "state_dict": sd,
        "robot": robot_sig,
        "config": config or {},
        "metrics": metrics or {},
        "versions": library_versions(),
    }
    buf = io.BytesIO()
    torch.save(ckpt, buf)
    return atomic_write_bytes(path, buf.getvalue())


def _check_structure(path: Path, ckpt: Any) -> None:
    """The checkpoint is a dict of this format with every required entry (names what is missing)."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        fmt = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise CheckpointMismatchError(f"{path}: not a joint-predictor checkpoint ({FORMAT}): {fmt!r}")
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise CheckpointMismatchError(
            f"{path}: the checkpoint lacks {', '.join(repr(k) for k in missing)} "
            f"(a {FORMAT} checkpoint has {', '.join(REQUIRED_KEYS)})")
    for key in ("model", "state_dict", "robot"):
        if not isinstance(ckpt[key], dict):
            raise CheckpointMismatchError(f"{path}: the checkpoint's {key!r} is a {type(ckpt[key]).__name__}, "
                                          "expected a dict")
    missing = [k for k in REQUIRED_MODEL_KEYS if k not in ckpt["model"]]
    if missing:
        raise CheckpointMismatchError(f"{path}: the checkpoint's 'model' lacks {', '.join(repr(k) for k in missing)}")
    bad = [k for k, v in ckpt["state_dict"].items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointMismatchError(f"{path}: state_dict entries {bad} are not tensors")


def _check_finite(path: Path, state_dict: dict[str, torch.Tensor]) -> None:
    """Every floating-point tensor is finite: a NaN weight makes every prediction NaN, and every
    solve then falls back without the run noticing."""
    bad = []
    for name, v in state_dict.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            bad.append(f"{name} ({int((~torch.isfinite(v)).sum())} of {v.numel()} values)")
    if bad:
        raise CheckpointMismatchError(f"{path}: non-finite weights in {', '.join(bad)}; "
                                      "retrain it with nnmpc-pretrain")


def load_checkpoint(
    path: str | Path,
    robot: Any | None = None,
    sample_time: float | None = None,
    *,
    expected_signature: dict[str, Any] | None = None,
    hidden: int | None = None,
    target: str | None = None,
    inputs: str | None = None,
    n_instances: int = 1,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    freeze_hidden: bool = True,
) -> tuple[JointMLPPredictor, dict[str, Any]]:
    """Load a joint predictor; returns ``(model, checkpoint_dict)``.

    Args:
        path: the checkpoint file (a bare name not found as a path: a packaged checkpoint).
        robot, sample_time: if given (both), the checkpoint's robot signature must match
            :func:`robot_signature` of them; ``expected_signature`` gives it directly instead.
        hidden, target, inputs: if given, the checkpoint's model must have them (``inputs``: one
            of :data:`~nnmpc.predictors.joint_mlp.INPUTS`).
        n_instances: output layers to replicate the pretrained one into (B robots).
        dtype, device: of the returned model.
        freeze_hidden: ``requires_grad=False`` on the hidden layer (online use).

    Raises:
        CheckpointNotFoundError: no file at ``path`` (or a directory).
        CheckpointMismatchError: unreadable, incomplete or non-finite; wrong format, robot,
            sampling or shapes (the message says which).
    """
    path = resolve_checkpoint_path(path)
    ckpt = _read(path)
    if expected_signature is None and robot is not None:
        if sample_time is None:
            raise ValueError("load_checkpoint: give sample_time together with robot")
        expected_signature = robot_signature(robot, sample_time)
    cfg = _model_options(path, ckpt, expected_signature, {"hidden": hidden, "target": target, "inputs": inputs})
    model = JointMLPPredictor(
        n_joints=cfg["n_joints"],
        hidden=cfg["hidden"],
        target=cfg["target"],
        inputs=cfg["inputs"],
        dtype=dtype,
    )
    _load_weights(path, model, ckpt["state_dict"], cfg, dtype)
    model = model.expand(n_instances, freeze_hidden=freeze_hidden)
    if device is not None:
        model = model.to(device)
    return model, ckpt


def _read(path: Path) -> dict[str, Any]:
    """The checkpoint dict at ``path``, weights only, of the expected structure."""
    if path.is_dir():
        raise CheckpointNotFoundError(f"checkpoint {path} is a directory, not a checkpoint file")
    if not path.is_file():
        raise CheckpointNotFoundError(f"checkpoint {path} not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated, foreign or unsafe (pickled objects) files
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointMismatchError(
            f"{path} is not a readable nnmpc checkpoint (truncated, foreign or not weights-only): "
            f"{type(exc).__name__}: {reason[:200]}"
        ) from None
    _check_structure(path, ckpt)
    return ckpt


def _model_options(path: Path, ckpt: dict[str, Any], expected_signature: dict[str, Any] | None,
                   wanted: dict[str, str | int | None]) -> dict[str, Any]:
    """The checkpoint's model options, checked against the robot's signature and the options
    asked for (``wanted``: None where any will do)."""
    if expected_signature is not None:
        diffs = signature_differences(expected_signature, ckpt["robot"])
        if diffs:
            raise CheckpointMismatchError(
                f"{path} was trained for a different robot or sampling: " + "; ".join(diffs)
            )
    cfg = dict(ckpt["model"])
    cfg.setdefault("inputs", "paper")  # checkpoints from before the option
    for key, want in wanted.items():
        if want is not None and cfg.get(key) != want:
            raise CheckpointMismatchError(
                f"{path}: checkpoint has {key}={cfg.get(key)!r}, expected {want!r}"
            )
    if expected_signature is not None and cfg["n_joints"] != expected_signature["n_joints"]:
        raise CheckpointMismatchError(
            f"{path}: checkpoint model has n_joints={cfg['n_joints']}, "
            f"the robot has {expected_signature['n_joints']}"
        )
    if cfg["inputs"] not in INPUTS:
        raise CheckpointMismatchError(
            f"{path}: checkpoint has inputs={cfg['inputs']!r}, this nnmpc knows {INPUTS}"
        )
    return cfg


def _load_weights(path: Path, model: JointMLPPredictor, sd: dict[str, torch.Tensor], cfg: dict[str, Any],
                  dtype: torch.dtype) -> None:
    """Load the finite weights ``sd`` into ``model`` (its tensors' shapes must match)."""
    _check_finite(path, sd)
    want_shapes = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    got_shapes = {k: tuple(v.shape) for k, v in sd.items()}
    if want_shapes != got_shapes:
        diffs = [
            f"{k}: checkpoint {got_shapes.get(k)} vs model {want_shapes.get(k)}"
            for k in sorted(set(want_shapes) | set(got_shapes))
            if want_shapes.get(k) != got_shapes.get(k)
        ]
        raise CheckpointMismatchError(
            f"{path}: tensor shapes do not match the model {cfg}: " + "; ".join(diffs)
        )
    model.load_state_dict({k: v.to(dtype) for k, v in sd.items()})


def load_default_predictor(
    n_instances: int = 1,
    dtype: torch.dtype = torch.float64,
    robot: Any | None = None,
    sample_time: float | None = None,
    device: torch.device | str | None = None,
    name: str = DEFAULT_NAME,
) -> JointMLPPredictor:
    """A packaged pretrained predictor for the paper arm (T = 0.5 s), hidden layer frozen.

    ``name``: :data:`DEFAULT_NAME` or :data:`PAPER_INPUTS_NAME` (the paper's 9 inputs). Pass
    ``robot`` and ``sample_time`` to have the checkpoint checked against them.
    """
    path = packaged_checkpoint_path(name)
    if not path.exists():
        how = REGENERATE.get(name, "python -m train.pretrain output.checkpoint=<path>")
        raise CheckpointNotFoundError(
            f"packaged checkpoint {path} is missing; regenerate it with `{how}`"
        )
    model, _ = load_checkpoint(
        path, robot, sample_time, n_instances=n_instances, dtype=dtype, device=device
    )
    return model
