"""Run directories: a unique default name per run, one live run per directory, no mixed runs.

- The default directory is ``outputs/DATE/HH-MM-SS-ffffff_PID`` (microseconds and the process
  id), so runs started in the same second never share one. The Hydra configs build it with the
  resolvers :func:`register_resolvers` installs (``${nnmpc.now:FMT}``, ``${nnmpc.pid:}``,
  ``${nnmpc.run_dir:GIVEN,DEFAULT}``); the Python API calls :func:`default_run_dir`.
- :func:`claim_run_dir` takes an exclusive lock (``.nnmpc.lock``, ``fcntl.flock``: the kernel drops
  it when the process dies, so the lock of a killed run is taken over) and refuses a directory
  that holds another run's files (:data:`RUN_FILES`) unless ``overwrite`` is set, in which case
  those files are removed first, so old and new results never mix.
"""

from __future__ import annotations

import os
import shutil
import socket
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

from omegaconf import OmegaConf

from nnmpc.errors import RunDirectoryError

RUN_FILES = ("config.yaml", "metrics.json", "timeseries.npz", "run.rrd")
"""Files that make a directory a run's (written by the runner and the loop)."""
LOCK_NAME = ".nnmpc.lock"
DEFAULT_ROOT = "outputs"

_PROCESS_STAMP: list[datetime] = []
_HELD: dict[Path, RunLock] = {}


def process_stamp() -> datetime:
    """The time of this process's first call: one run directory name per console-script run,
    however often the config is composed."""
    if not _PROCESS_STAMP:
        _PROCESS_STAMP.append(datetime.now())
    return _PROCESS_STAMP[0]


def run_dir_name(when: datetime | None = None, pid: int | None = None) -> str:
    """``DATE/HH-MM-SS-ffffff_PID`` for ``when`` (default: now) and ``pid`` (default: this process)."""
    when = datetime.now() if when is None else when
    return f"{when:%Y-%m-%d}/{when:%H-%M-%S-%f}_{os.getpid() if pid is None else pid}"


def default_run_dir(root: str | Path = DEFAULT_ROOT) -> Path:
    """A fresh default run directory under ``root`` (relative paths: the working directory)."""
    return Path(root) / run_dir_name()


def register_resolvers() -> None:
    """Install the config resolvers of the run-directory names (idempotent):

    ``${nnmpc.now:FMT}`` the process's start time formatted with ``FMT`` (``strftime``);
    ``${nnmpc.pid:}`` the process id; ``${nnmpc.run_dir:GIVEN,DEFAULT}`` GIVEN unless it is null.
    """
    OmegaConf.register_new_resolver("nnmpc.now", lambda fmt: process_stamp().strftime(fmt), replace=True)
    OmegaConf.register_new_resolver("nnmpc.pid", lambda: os.getpid(), replace=True)
    OmegaConf.register_new_resolver("nnmpc.run_dir", lambda given, default: default if given in (None, "") else given,
                                    replace=True)


def _missing_root(path: Path) -> Path | None:
    """The topmost ancestor of ``path`` (itself included) that does not exist yet."""
    top = None
    for p in [path, *path.parents]:
        if p.exists():
            break
        top = p
    return top


def _holder(path: Path) -> str:
    try:
        text = path.read_text().split()
    except OSError:
        return "another process"
    return f"process {text[0]} on {text[1]}" if len(text) >= 2 else "another process"


def _lock(path: Path) -> int:
    """An fd holding an exclusive flock on ``path`` (created if missing); RunDirectoryError if a
    live process holds it."""
    import fcntl  # POSIX only: imported where the lock is taken, so the module imports anywhere

    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunDirectoryError(
                f"run directory {path.parent} is in use by {_holder(path)} (lock file {path.name}); "
                "wait for that run to end, or choose another run_dir") from None
        try:  # the holder before us may have removed the file between our open and our flock
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
            return fd
        os.close(fd)


@dataclass
class RunLock:
    """This process's claim on a run directory (see :func:`claim_run_dir`).

    Attributes:
        path: the run directory.
        created: the directory did not exist before the claim.
        removed: files of an earlier run removed because of ``overwrite``.
    """

    path: Path
    fd: int
    created_root: Path | None = None
    removed: list[str] = field(default_factory=list)

    @property
    def created(self) -> bool:
        return self.created_root is not None

    @property
    def held(self) -> bool:
        return self.fd >= 0

    def release(self) -> None:
        """Give the directory up (the lock file is removed); idempotent."""
        if self.fd < 0:
            return
        _HELD.pop(self.path.resolve(), None)
        (self.path / LOCK_NAME).unlink(missing_ok=True)
        os.close(self.fd)
        self.fd = -1

    def discard(self) -> None:
        """Release, and remove the directory if this claim created it (a run that never started:
        a user error found after the claim). A directory that existed keeps what it had."""
        created_root = self.created_root
        self.release()
        if created_root is None:
            return
        shutil.rmtree(self.path, ignore_errors=True)
        for parent in self.path.parents:  # empty parents this claim created (outputs/DATE/)
            if parent != created_root and created_root not in parent.parents:
                break
            try:
                parent.rmdir()
            except OSError:
                break


def held_lock(path: str | Path) -> RunLock | None:
    """This process's claim on ``path``, if it holds one."""
    return _HELD.get(Path(path).resolve())


def claim_run_dir(path: str | Path, overwrite: bool = False) -> RunLock:
    """Create ``path`` if needed, lock it for this process and make sure no other run's files
    are in it.

    A claim this process already holds on ``path`` is returned as it is (the console script
    claims before Hydra starts, the run claims again).

    Raises:
        RunDirectoryError: ``path`` is a file or cannot be created; another live process holds
            it; it holds another run's files and ``overwrite`` is false.
    """
    path = Path(path)
    held = held_lock(path)
    if held is not None and held.held:
        return held
    if path.exists() and not path.is_dir():
        raise RunDirectoryError(f"run_dir={str(path)!r} is invalid: it is a file, not a directory")
    created_root = _missing_root(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd = _lock(path / LOCK_NAME)
    except OSError as exc:
        raise RunDirectoryError(f"run_dir={str(path)!r} is invalid: cannot create or lock it: "
                                f"{exc.strerror or exc}") from None
    lock = RunLock(path, fd, created_root)
    _HELD[path.resolve()] = lock
    try:
        others = [name for name in RUN_FILES if (path / name).exists()]
        if others and not overwrite:
            raise RunDirectoryError(
                f"run directory {path} holds another run's files ({', '.join(others)}); "
                "choose another run_dir, or add overwrite=true to replace them")
        for name in others:
            (path / name).unlink()
        figures = path / "figures"
        if others and figures.is_dir():
            for png in figures.glob("*.png"):
                png.unlink()
        lock.removed = others
    except BaseException:
        lock.discard()
        raise
    return lock
