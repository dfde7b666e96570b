"""What the console scripts share: where the configs are, the check before Hydra starts, and how a
user error reaches the user.

``nnmpc-run`` and ``nnmpc-pretrain`` are Hydra apps. Before Hydra creates a run directory,
:func:`precheck` composes the same config from the same command line (plain single runs only:
not ``-m``, ``--help``, ``--cfg``, ``--info``, ``-cp``/``-cn``/``-cd``) and hands it to the script's
check, so a bad override, config value, checkpoint or path is reported before anything is written.
A user error (:func:`nnmpc.errors.find_user_error`) prints one block on stderr and exits with
status 2 (:func:`exit_user_error`); ``debug=true`` or ``HYDRA_FULL_ERROR=1`` raises it instead.

The console scripts' entry points are here (:func:`run_main`, ``report_main``, ...): this module
imports nothing heavy, and each entry imports its script's module (torch, Hydra) inside a
handler, so a Ctrl-C during start-up exits with status 130 and one line instead of a traceback
from ``import torch``. A script that finished (status 0, or the status it chose) leaves through
:func:`exit_now`: the exit handlers run and the standard streams are flushed, and the interpreter's
teardown of torch's modules (about 0.4 s, nothing of the run's in it) is skipped.
"""

from __future__ import annotations

import atexit
import importlib
import os
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from nnmpc.errors import EXIT_INTERRUPTED, EXIT_USER_ERROR, debug_requested, find_user_error, format_user_error


def entry(prog: str, target: str) -> NoReturn:
    """Import ``target`` (``module:function``) and call it, as the console script ``prog``, then
    exit (:func:`exit_now`) with status 0 or the status it exits with; a KeyboardInterrupt that
    reaches here (Ctrl-C while torch or Hydra is still being imported, or before the script
    installs its own handler) exits with status 130 and one line."""
    try:
        module, _, name = target.partition(":")
        main = getattr(importlib.import_module(module), name)
        try:
            main()
        except SystemExit as exc:
            if exc.code is not None and not isinstance(exc.code, int):
                raise  # a message: the interpreter prints it (status 1)
            exit_now(exc.code or 0)
        exit_now(0)
    except KeyboardInterrupt:
        sys.stderr.write(f"\n{prog}: interrupted during start-up; nothing was run\n")
        sys.stderr.flush()
        raise SystemExit(EXIT_INTERRUPTED) from None


def exit_now(status: int) -> NoReturn:
    """End a console script's process with ``status`` as the interpreter would, less its teardown.

    The exit handlers run (:mod:`atexit`: logging's flush and close of ``runner.log``, the Rerun
    SDK's shutdown, multiprocessing's joins) and stdout and stderr are flushed; then the process
    ends (:func:`os._exit`) without the interpreter freeing every module and object one by one,
    which for torch's thousands of modules takes about 0.4 s and writes nothing. Everything a
    script writes is closed by then (atomic writes, ``numpy.savez``, the recording's file sink).
    Falls back to ``SystemExit`` (the interpreter's own exit) while a non-daemon thread still runs
    (the interpreter would wait for it), under a profiler or tracer (``python -m cProfile``,
    coverage and debuggers write their results at the interpreter's exit) or where the streams
    cannot be flushed (a closed pipe: the interpreter reports it and exits with status 120)."""
    main = threading.main_thread()
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not main):
        raise SystemExit(status)
    if sys.getprofile() is not None or sys.gettrace() is not None:
        raise SystemExit(status)
    atexit._run_exitfuncs()
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):
        raise SystemExit(status) from None
    os._exit(status)


def run_main() -> None:
    """Console script ``nnmpc-run`` (:func:`nnmpc.runner.main`)."""
    entry("nnmpc-run", "nnmpc.runner:main")


def report_main() -> None:
    """Console script ``nnmpc-report`` (:func:`nnmpc.report.main`)."""
    entry("nnmpc-report", "nnmpc.report:main")


def aggregate_main() -> None:
    """Console script ``nnmpc-aggregate`` (:func:`nnmpc.aggregate.main`)."""
    entry("nnmpc-aggregate", "nnmpc.aggregate:main")


def pretrain_main() -> None:
    """Console script ``nnmpc-pretrain`` (``train.pretrain.main``)."""
    entry("nnmpc-pretrain", "train.pretrain:main")


def signature_default(*, _node_: Any, _parent_: Any) -> Any:
    """``${nnmpc.default:}``: the default of the key that holds it, read from the signature (or
    ``Options`` dataclass) of its node's ``_target_``: a config lists a key (so that
    ``solver.max_iter=8`` overrides it) without stating its default a second time.

    None where there is none to read: a target that cannot be located (its instantiation reports
    it) or a key it has no default for (the target check refuses a key it does not take)."""
    from hydra.utils import get_object

    from nnmpc.params import defaults_of

    target = _parent_.get("_target_") if hasattr(_parent_, "get") else None
    try:
        defaults = defaults_of(get_object(str(target)))
    except Exception:  # not locatable: Hydra's instantiation names it
        return None
    value = defaults.get(_node_._key())
    return list(value) if isinstance(value, tuple) else value


def install_config_resolvers() -> None:
    """Install the resolver the config files use (``${nnmpc.default:}``; idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("nnmpc.default"):
        OmegaConf.register_new_resolver("nnmpc.default", signature_default, use_cache=False)


def conf_dir() -> Path:
    """The config directory: ``nnmpc/conf`` in an installed wheel, the repository's top-level
    ``conf/`` in a source checkout (an editable install). The two are the same files: the wheel
    carries ``conf/`` as the package data of ``nnmpc.conf``. Installs the resolver the files use
    (:func:`install_config_resolvers`)."""
    install_config_resolvers()
    here = Path(__file__).resolve().parent
    for candidate in (here / "conf", here.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return candidate
    raise RuntimeError(f"nnmpc's configs are missing: neither {here / 'conf'} nor {here.parent / 'conf'} "
                       "holds config.yaml (a broken install; reinstall nnmpc)")


def exit_user_error(exc: BaseException, prog: str, outcome: str = "nothing was run") -> NoReturn:
    """Print the user error ``exc`` as one block on stderr and exit with status 2."""
    sys.stderr.write(format_user_error(exc, prog, outcome))
    sys.stderr.flush()
    raise SystemExit(EXIT_USER_ERROR)


def _debug_override(overrides: Sequence[str]) -> bool:
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        if key == "debug":
            return value.strip().lower() in ("true", "1", "yes", "on")
    return False


def _single_run_overrides(argv: Sequence[str]) -> list[str] | None:
    """The overrides of a plain single run of a Hydra app (None for anything else)."""
    from hydra._internal.utils import get_args_parser

    try:
        args = get_args_parser().parse_args(list(argv))
    except SystemExit:  # Hydra parses again and reports the usage error itself
        return None
    others = (args.help, args.hydra_help, args.cfg, args.info, args.multirun, args.shell_completion,
              args.experimental_rerun, args.config_path, args.config_name, args.config_dir, args.resolve)
    if any(x not in (None, False) for x in others):
        return None
    return list(args.overrides)


def precheck(prog: str, config_name: str, check: Callable[[Any], None], argv: Sequence[str] | None = None) -> None:
    """Compose ``config_name`` with the command line's overrides (Hydra node included) and call
    ``check(cfg)``; a user error exits with status 2 before Hydra starts.

    Skipped (Hydra handles it) for anything but a plain single run, for ``hydra.mode=MULTIRUN``,
    and where the config cannot be resolved outside a running Hydra app (``${hydra:...}``
    interpolations in user keys).
    """
    from hydra import compose, initialize_config_dir
    from hydra.types import RunMode
    from omegaconf.errors import InterpolationResolutionError, MissingMandatoryValue

    overrides = _single_run_overrides(sys.argv[1:] if argv is None else argv)
    if overrides is None:
        return
    cfg = None
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3", job_name=prog):
            cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
        if cfg.hydra.mode == RunMode.MULTIRUN:
            return
        check(cfg)
    except (InterpolationResolutionError, MissingMandatoryValue):
        return
    except Exception as exc:
        user = find_user_error(exc)
        debug = _debug_override(overrides) or (cfg is not None and bool(cfg.get("debug", False)))
        if user is None or debug_requested(debug):
            raise
        exit_user_error(user, prog)


def without_hydra(cfg: Any) -> Any:
    """A copy of a composed config without its ``hydra`` node (what Hydra's task function gets)."""
    import copy

    from omegaconf import open_dict

    out = copy.deepcopy(cfg)
    with open_dict(out):
        out.pop("hydra", None)
    return out
