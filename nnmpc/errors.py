"""What went wrong, for whom: errors in what the user asked for versus bugs.

A :class:`UserError` is a mistake in the input (a config value, a checkpoint, a path, a scenario):
the console scripts print its message as one block on stderr and exit with status
:data:`EXIT_USER_ERROR`, without a traceback (``debug=true`` or ``HYDRA_FULL_ERROR=1`` shows it).
Anything else is an internal error and keeps its traceback.

This module imports nothing heavy, so every part of the package (the robot description
included) can subclass :class:`UserError`::

    from nnmpc.errors import UserError

    class RobotConfigError(UserError, ValueError): ...
"""

from __future__ import annotations

import os
from collections.abc import Iterable

EXIT_USER_ERROR = 2
"""Exit status of a console script for a user error (argparse's convention for bad usage)."""

EXIT_NOT_CONTROLLED = 3
"""Exit status of ``nnmpc-run`` when the run finished but the controller did not control (the
health verdict of its metrics, :func:`nnmpc.sim.metrics.health`, says why)."""

EXIT_OUTPUT_ERROR = 4
"""Exit status of a console script when its outputs could not be written (a full disk, a
read-only directory); the message says what was kept."""

EXIT_INTERRUPTED = 130
"""Exit status after Ctrl-C or SIGTERM (the shell's 128 + SIGINT)."""


class UserError(Exception):
    """An error in the user's input; the message says which key or file, the value and what is
    allowed. Reported without a traceback."""


class ConfigError(UserError, ValueError):
    """A config value is out of range; the message names the key, the value and the range."""


class RunDirectoryError(UserError):
    """The run directory cannot be used: another live run holds it, or it holds another run's
    files (``overwrite=true`` replaces them), or it is not a writable directory."""


class RecordingError(UserError):
    """The recording (``run.rrd``, a live viewer) failed after the run's results were written."""


class OutputError(Exception):
    """An output file or directory could not be written (no space left, read-only, no
    permission): a failure of the machine, not of the input. The message names the path, the
    reason and what was kept; console scripts print it as one block and exit with
    :data:`EXIT_OUTPUT_ERROR`."""


def output_error(path: object, exc: OSError, kept: str) -> OutputError:
    """An :class:`OutputError` for the ``OSError`` ``exc`` raised while writing ``path``;
    ``kept`` says what is there (complete, or marked partial)."""
    reason = exc.strerror or str(exc)
    return OutputError(f"cannot write {path}: {reason}; {kept}")


def _is_signature_error(exc: BaseException) -> bool:
    """A TypeError raised by the call itself (an unknown or missing keyword), not inside the target."""
    if not isinstance(exc, TypeError):
        return False
    text = str(exc)
    tb, depth = exc.__traceback__, 0
    while tb is not None:
        depth, tb = depth + 1, tb.tb_next
    return depth <= 1 and any(s in text for s in ("unexpected keyword argument", "required positional argument",
                                                  "required keyword-only argument"))


def _hydra_user_error(exc: BaseException) -> bool:
    """Hydra's composition errors (bad override, unknown group option, missing config) are user
    errors; its instantiation errors only when the target cannot be found or does not take the
    arguments given. Other instantiation errors wrap what the target raised, judged on its own."""
    # here, not at the top: every layer imports this module, and the robot alone needs no Hydra
    from hydra.errors import CompactHydraException, InstantiationException

    if not isinstance(exc, CompactHydraException):
        return False
    if not isinstance(exc, InstantiationException):
        return True
    cause = exc.__cause__
    return str(exc).startswith("Error locating target") or (cause is not None and _is_signature_error(cause))


def _chain(exc: BaseException) -> Iterable[BaseException]:
    seen: set[int] = set()
    cur: BaseException | None = exc
    while cur is not None and id(cur) not in seen:
        seen.add(id(cur))
        yield cur
        cur = cur.__cause__


def find_user_error(exc: BaseException) -> BaseException | None:
    """The user error behind ``exc`` (itself, or a cause it wraps, e.g. inside Hydra's
    ``InstantiationException``), or None when ``exc`` is an internal error."""
    types = (UserError,)
    for e in _chain(exc):
        if isinstance(e, types) or _hydra_user_error(e):
            return e
    return None


def describe(exc: BaseException) -> str:
    """The message of a user error; for Hydra's instantiation errors ``<config key>: <what the
    call said>``, for its composition errors the message and the OmegaConf cause."""
    text = str(exc).strip()
    if type(exc).__name__ == "InstantiationException":
        lines = text.splitlines()
        key = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("full_key:")), None)
        msg = lines[0] if exc.__cause__ is None or text.startswith("Error locating target") else str(exc.__cause__)
        return f"{key}: {msg}" if key else msg
    if exc.__cause__ is not None and type(exc.__cause__).__module__.startswith("omegaconf"):
        text = f"{text}\n{exc.__cause__}"
    text = text.split("\nConfig search path:")[0]  # Hydra's search path: noise for a user
    return text or type(exc).__name__


def format_user_error(exc: BaseException, prog: str, outcome: str = "nothing was run") -> str:
    """The one block a console script prints for a user error (ends with a newline): the
    message, indented continuation lines, and what happened (``outcome``)."""
    lines = describe(exc).splitlines()
    body = [ln if ln.startswith("  ") else f"  {ln.strip()}" for ln in lines[1:] if ln.strip()]
    if len(body) == 1 and lines[0].endswith(":"):  # "invalid config:" and one bad key: one line
        lines, body = [f"{lines[0]} {body[0].strip()}"], []
    hint = f"{prog}: {outcome}; debug=true or HYDRA_FULL_ERROR=1 shows the traceback"
    return "\n".join([f"{prog}: error: {lines[0]}", *body, hint]) + "\n"


def debug_requested(debug_flag: object = False) -> bool:
    """Whether tracebacks were asked for: a ``debug=true`` config key or ``HYDRA_FULL_ERROR=1``."""
    env = os.environ.get("HYDRA_FULL_ERROR", "")
    return bool(debug_flag) or env not in ("", "0")


#: how many robots' messages a campaign's error lists before it counts the rest
SHOWN_ROBOTS = 5


def robot_errors(messages: list[tuple[int, str]], robots: int) -> list[str]:
    """Per-robot messages (robot index, message) as the lines of one error: a message every one
    of the ``robots`` robots has is listed once without a robot; the others are listed for the
    first :data:`SHOWN_ROBOTS` robots that have them, then counted."""
    by_message: dict[str, list[int]] = {}
    for b, msg in messages:
        by_message.setdefault(msg, []).append(b)
    lines = [msg for msg, bs in by_message.items() if len(set(bs)) == robots and robots > 1]
    common = set(lines)
    rest = [(b, msg) for b, msg in messages if msg not in common]
    if robots == 1:
        return [msg for _, msg in rest]
    shown = sorted({b for b, _ in rest})[:SHOWN_ROBOTS]
    lines += [f"robot {b}: {msg}" for b, msg in rest if b in shown]
    more = len({b for b, _ in rest}) - len(shown)
    if more > 0:
        lines.append(f"... and {more} more robot(s) with invalid draws (robots are numbered from 0; each draw "
                     "comes from seed and the robot's number)")
    return lines
