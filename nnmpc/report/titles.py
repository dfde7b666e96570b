"""What the report's titles, legends and caption say about the runs.

A figure's title is one line: the quantity, the scenario, and what the user changed on the command
line, with long values cut short. The command line is the one Hydra recorded in the run's
``.hydra/overrides.yaml`` (``nnmpc-run``); a run without one (``nnmpc.run``, a composed config) gets
it reconstructed: the experiment whose composed config is nearest to the run's
(``experiment=panda_dynamic``), followed by the keys in which the run differs from it. The full
settings (every override whole, and every key in which the runs differ from the project's
defaults) go into ``caption.txt`` beside the figures.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nnmpc.cli import conf_dir
from nnmpc.io import atomic_write_bytes
from nnmpc.report.data import RunData, _ignored, differences, flatten

log = logging.getLogger(__name__)

#: The longest value a title shows whole; longer ones are cut with "…" (the caption has them whole).
VALUE_CHARS = 20
#: Characters of a one-line title per inch of figure width (at 9 pt an inch holds about 15).
CHARS_PER_INCH = 14
CAPTION = "caption.txt"


def recorded_overrides(run_dir: str | Path) -> list[str] | None:
    """The overrides ``nnmpc-run`` was given for the run in ``run_dir`` (Hydra's
    ``.hydra/overrides.yaml``), without those that do not describe the experiment (paths,
    display); None where the run recorded none."""
    path = Path(run_dir) / ".hydra" / "overrides.yaml"
    if not path.is_file():
        return None
    try:
        items = OmegaConf.to_container(OmegaConf.load(path))
    except (OmegaConfBaseException, ValueError, OSError) as exc:
        log.info("%s: not readable (%s); the command line is reconstructed from config.yaml", path, exc)
        return None
    if not isinstance(items, list):
        return None
    return [str(o) for o in items if not _ignored(str(o).lstrip("+~").partition("=")[0])]


@functools.lru_cache(maxsize=64)
def _composed(overrides: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, str]] | None:
    """The project's config for ``overrides``, flattened, without ignored keys, and which of its
    keys are plain interpolations of which (``plant.theta0`` → ``robot.theta0``); None if it does
    not compose."""
    try:
        with initialize_config_dir(config_dir=str(conf_dir()), version_base="1.3"):
            cfg = compose("config", overrides=list(overrides))
        plain = OmegaConf.to_container(cfg, resolve=True)
        raw = OmegaConf.to_container(cfg, resolve=False)
    except Exception as exc:  # a broken project config must not stop the report
        log.info("cannot compose the config for %s (%s)", list(overrides), exc)
        return None
    links = {k: v[2:-1] for k, v in flatten(raw).items()
             if isinstance(v, str) and v.startswith("${") and v.endswith("}") and ":" not in v}
    return {k: v for k, v in flatten(plain).items() if not _ignored(k)}, links


def _scenario_choice(scenario_name: str) -> str | None:
    """The ``conf/scenario/`` file of the scenario named ``scenario_name``."""
    files = sorted((conf_dir() / "scenario").glob("*.yaml"))
    for p in files:
        if p.stem == scenario_name:
            return p.stem
    return next((p.stem for p in files if f"name: {scenario_name}\n" in p.read_text()), None)


def default_settings(scenario_name: str) -> dict[str, Any] | None:
    """The project's defaults with the scenario named ``scenario_name``, flattened (None if no
    scenario file has that name or the config does not compose)."""
    choice = _scenario_choice(scenario_name)
    composed = None if choice is None else _composed((f"scenario={choice}",))
    return None if composed is None else composed[0]


def _changes(flat: dict[str, Any], base: dict[str, Any]) -> list[str]:
    """``key=value`` of ``flat`` where it differs from ``base`` (keys ``flat`` lacks left out)."""
    return [c for c in differences([flat, base], set(flat) | set(base))[0] if not c.endswith("=–")]


def reconstructed_overrides(flat: dict[str, Any], scenario_name: str) -> list[str]:
    """A command line that gives the flattened config ``flat``: ``experiment=NAME`` for the
    packaged experiment of its scenario nearest to it (none where the plain defaults with its
    scenario are nearer), then the keys in which ``flat`` differs from that, without keys that
    follow another by interpolation."""
    choice = _scenario_choice(scenario_name)
    bases: list[tuple[str, tuple[dict[str, Any], dict[str, str]]]] = []
    for path in sorted((conf_dir() / "experiment").glob("*.yaml")):
        text = path.read_text()
        if "/scenario:" in text and f"/scenario: {choice}\n" not in text:
            continue  # an experiment of another scenario
        composed = _composed((f"experiment={path.stem}",))
        if composed is not None:
            bases.append((f"experiment={path.stem}", composed))
    plain = None if choice is None else _composed((f"scenario={choice}",))
    if plain is not None:  # last: an experiment as near as the plain defaults is named
        bases.append(("", plain))
    best: tuple[str, list[str], dict[str, str]] | None = None
    for name, (base, links) in bases:
        items = _changes(flat, base)
        if best is None or len(items) < len(best[1]):
            best = (name, items, links)
    if best is None:
        return []
    name, items, links = best
    return ([name] if name else []) + _without_interpolated(items, links)


def _without_interpolated(items: list[str], links: dict[str, str]) -> list[str]:
    """``items`` without those whose key the config interpolates from another item's key
    (``plant.theta0: ${robot.theta0}``: the ``robot.theta0`` item stands for both)."""
    keys = {item.partition("=")[0] for item in items}
    return [item for item in items if links.get(item.partition("=")[0]) not in keys]


def command_line(runs: Sequence[RunData]) -> list[str]:
    """What the user changed for these runs, the same for all of them: the recorded overrides
    every run shares, or (where a run recorded none) the reconstruction from what their configs
    share."""
    recorded = [recorded_overrides(r.path) for r in runs]
    if all(o is not None for o in recorded):
        first, *others = recorded
        assert first is not None
        return [o for o in first if all(o in other for other in others if other is not None)]
    if not runs[0].cfg:
        return []
    flats = [{k: v for k, v in flatten(r.cfg).items() if not _ignored(k)} for r in runs]
    shared = {k: v for k, v in flats[0].items() if all(repr(f.get(k)) == repr(v) for f in flats[1:])}
    return reconstructed_overrides(shared, runs[0].scenario_name)


def label_runs(runs: list[RunData]) -> tuple[str, list[str]]:
    """Set each run's legend label to what differs among the runs (a key that follows another by
    interpolation left out; its directory name when nothing differs), and return the title (the
    scenario or scenarios) and the shared command line (:func:`command_line`)."""
    flats = [{k: v for k, v in flatten(r.cfg).items() if not _ignored(k)} for r in runs]
    per_run = differences(flats) if len(runs) > 1 else [[] for _ in runs]
    choice = _scenario_choice(runs[0].scenario_name) if len(runs) > 1 else None
    composed = None if choice is None else _composed((f"scenario={choice}",))
    if composed is not None:
        per_run = [_without_interpolated(items, composed[1]) for items in per_run]
    for r, items in zip(runs, per_run, strict=True):
        r.label = ", ".join(items) if items else r.path.name
    if len({r.label for r in runs}) < len(runs):
        for r in runs:
            r.label = f"{r.label} ({r.path.name})" if len(runs) > 1 else r.label
    scenarios = sorted({r.scenario_title for r in runs})
    return " | ".join(scenarios), command_line(runs)


def shorten(item: str, chars: int = VALUE_CHARS) -> str:
    """``key=value`` with a value longer than ``chars`` cut to ``chars`` characters and "…"."""
    key, sep, value = item.partition("=")
    if not sep or len(value) <= chars:
        return item
    return f"{key}={value[: chars - 1].rstrip()}…"


def title_line(what: str, title: str, settings: Sequence[str], chars: int = 8 * CHARS_PER_INCH) -> str:
    """One line: ``what — title · setting, setting, …`` with each value shortened, and as many
    settings as fit in ``chars`` characters; the rest counted (the caption lists them)."""
    head = f"{what} — {title}"
    items = [shorten(s) for s in settings]
    if not items:
        return head
    line, shown = head + " · " + items[0], 1
    for item in items[1:]:
        more = len(items) - shown - 1
        tail = f" … +{more} in {CAPTION}" if more else ""
        if len(line) + 2 + len(item) + len(tail) > chars:
            break
        line, shown = f"{line}, {item}", shown + 1
    if shown < len(items):
        line += f" … +{len(items) - shown} in {CAPTION}"
    return line


def caption_text(runs: Sequence[RunData], title: str, settings: Sequence[str], figures: Sequence[Path]) -> str:
    """The caption: the scenario, the runs with their legend labels and command lines, the
    shared command line whole, every key in which the runs differ from the project's defaults
    (with its value), and the figures."""
    lines = [f"{title}: figures of nnmpc-report", ""]
    lines.append("runs:")
    for r in runs:
        recorded = recorded_overrides(r.path)
        how = "command line" if recorded is not None else "reconstructed command line (none recorded)"
        own = recorded if recorded is not None else command_line([r])
        label = f" [{r.label}]" if len(runs) > 1 else ""
        lines.append(f"  {r.path}{label}")
        lines.append(f"    {how}: {' '.join(own) if own else '(the defaults)'}")
    lines += ["", "command line shared by the runs:"]
    lines += [f"  {s}" for s in settings] or ["  (the defaults)"]
    base = default_settings(runs[0].scenario_name) if runs and runs[0].cfg else None
    if base is not None:
        flats = [{k: v for k, v in flatten(r.cfg).items() if not _ignored(k)} for r in runs]
        shared = {k: v for k, v in flats[0].items() if all(repr(f.get(k)) == repr(v) for f in flats[1:])}
        every = sorted(f"{k}={v}" for k, v in shared.items() if repr(base.get(k)) != repr(v))
        lines += ["", f"settings that differ from the project's defaults (scenario={runs[0].scenario_name}):"]
        lines += [f"  {s}" for s in every] or ["  (none)"]
    lines += ["", "figures: " + ", ".join(p.name for p in figures)]
    return "\n".join(lines) + "\n"


def write_caption(runs: Sequence[RunData], title: str, settings: Sequence[str], figures: Sequence[Path],
                  out: Path) -> Path:
    """Write :func:`caption_text` to ``out/caption.txt`` (atomically); returns its path."""
    path = Path(out) / CAPTION
    atomic_write_bytes(path, caption_text(runs, title, settings, figures).encode())
    return path
