"""Reading a recording back: what entities it holds, with which components, how many rows, when.

    >>> rec = read_recording("outputs/DATE/TIME/run.rrd")
    >>> rec["/plots/voltage/u"].rows, rec["/plots/voltage/u"].time_range("step")
    (220, (0, 219))
    >>> rec["/plots/voltage/u"].static_value("SeriesLines:names")
    ['V1', 'V2', 'V3', 'V4']

Built on ``rerun.chunk.RrdReader`` (rerun-sdk 0.41): every chunk of the file's first recording
store is visited once; nothing is decoded but the index columns and the (small) static values.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class EntityInfo:
    """What a recording holds at one entity path.

    archetypes: archetype names (``Scalars``, ``Capsules3D``, ...), static and temporal alike.
    components: component columns (``Scalars:scalars``, ``SeriesLines:names``, ...).
    rows: temporal rows (one per logged sample); static_rows: rows logged as static.
    chunks: temporal chunks. times: timeline name → (first, last) value of the temporal rows
    (``step``: sample index; ``sim_time``: ns, Rerun's duration unit; ``log_time``: ns since epoch).
    static_values: component → its last static value as Python objects (lists).
    last_values: component → the value of its last temporal row (in file order).
    """

    path: str
    archetypes: set[str] = field(default_factory=set)
    components: set[str] = field(default_factory=set)
    rows: int = 0
    static_rows: int = 0
    chunks: int = 0
    times: dict[str, tuple[int, int]] = field(default_factory=dict)
    static_values: dict[str, Any] = field(default_factory=dict)
    last_values: dict[str, Any] = field(default_factory=dict)

    @property
    def is_static(self) -> bool:
        """Only static data here (logged once, valid at every time)."""
        return self.static_rows > 0 and self.rows == 0

    def time_range(self, timeline: str = "step") -> tuple[int, int] | None:
        return self.times.get(timeline)

    def static_value(self, component: str) -> Any:
        return self.static_values.get(component)


@dataclass
class Recording(Mapping[str, EntityInfo]):
    """Entity path (``/world/robot/links``) → :class:`EntityInfo`, plus the file's stores."""

    path: Path
    entities: dict[str, EntityInfo]
    application_id: str
    blueprints: int

    def __getitem__(self, key: str) -> EntityInfo:
        return self.entities[key if key.startswith("/") else "/" + key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.entities)

    def __len__(self) -> int:
        return len(self.entities)

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and (key if key.startswith("/") else "/" + key) in self.entities

    def summary(self) -> str:
        """One line per entity: path, archetypes, rows (static rows), step range."""
        lines = []
        for path in sorted(self.entities):
            e = self.entities[path]
            steps = e.time_range("step")
            lines.append(f"{path:45s} {','.join(sorted(e.archetypes)):30s} rows={e.rows:<6d} static={e.static_rows}"
                         + (f" step={steps[0]}..{steps[1]}" if steps else ""))
        return "\n".join(lines)


def read_recording(path: str | Path) -> Recording:
    """Summarise the ``.rrd`` file at ``path`` (its first recording store) entity by entity.

    Raises FileNotFoundError for a missing file and ValueError (naming the file) for one that
    Rerun cannot read or that holds no recording."""
    from rerun.chunk import RrdReader  # rerun loads on first use (see nnmpc.viz.rerun_logger)

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such recording")
    try:
        reader = RrdReader(path)
        stores = reader.recordings()
        chunks = list(reader.stream()) if stores else []
        blueprints = len(reader.blueprints())
    except Exception as exc:  # rerun raises its own error types for unreadable files
        raise ValueError(f"{path}: not a readable Rerun recording ({exc})") from exc
    if not stores:
        raise ValueError(f"{path}: holds no recording store")
    entities: dict[str, EntityInfo] = {}
    for chunk in chunks:
        name = str(chunk.entity_path)
        info = entities.setdefault(name, EntityInfo(name))
        batch = chunk.to_record_batch()
        for f in batch.schema:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if meta.get("rerun:kind") != "data":
                continue
            info.components.add(f.name)
            if "rerun:archetype" in meta:
                info.archetypes.add(meta["rerun:archetype"].rsplit(".", 1)[-1])
            if batch.num_rows:
                last = batch.column(f.name)[batch.num_rows - 1].as_py()
                (info.static_values if chunk.is_static else info.last_values)[f.name] = last
        if chunk.is_static:
            info.static_rows += chunk.num_rows
            continue
        info.rows += chunk.num_rows
        info.chunks += 1
        for timeline in chunk.timeline_names:
            col = batch.column(timeline).cast("int64").to_pylist()
            lo, hi = min(col), max(col)
            old = info.times.get(timeline)
            info.times[timeline] = (lo, hi) if old is None else (min(old[0], lo), max(old[1], hi))
    return Recording(path, entities, stores[0].application_id, blueprints)
