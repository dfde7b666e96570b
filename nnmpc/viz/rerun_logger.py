"""One class that owns the Rerun recording of a run.

Entity layout (mirrors the scene; docs/recording.md#entities lists it with the panels):

    world                      ViewCoordinates, static: right-handed, z up
    world/robot/links          Capsules3D, the arm's collision capsules (C of them) at each sample
    world/robot/meshes/<link>  Transform3D, the pose of moving link <link> at each sample (static for
                               parts fixed to the world); its children <part> hold the link's
                               meshes: static Asset3D (STL) + static Transform3D (the mesh's place
                               in the link frame). Robots without meshes (the paper's arm) log none.
    world/robot/ee             Points3D, the end effector at each sample
    world/robot/ee_trace       LineStrips3D, the end-effector path so far (bounded)
    world/desired/path         LineStrips3D, static: the whole desired path
    world/desired/point        Points3D, the desired point (or target) at each sample
    world/obstacles/<name>     Boxes3D (static) or translucent Ellipsoids3D (moving spheres)
    world/prediction/ee        LineStrips3D, the NMPC's predicted EE path over the horizon
    world/prediction/<name>    LineStrips3D + Points3D, an object's forecast over the horizon
    plots/<group>/<series>     Scalars, every time series (names and colours: static SeriesLines)
    events                     TextLog, what happened when

Timelines: ``step`` (sample index k) and ``sim_time`` (k·T, seconds). Static data is logged once.
"""

from __future__ import annotations

import logging
import math
import os
from collections import deque
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

ArrayLike = np.ndarray | Sequence[float]

#: Where the links' meshes go (``<ROBOT_MESHES>/<link name>/<part>``, rr.Asset3D under the link's
#: rr.Transform3D); the collision capsules stay in ``world/robot/links``.
ROBOT_MESHES = "world/robot/meshes"
MESH_COLOR = (200, 200, 205, 255)  # albedo of the STL meshes (they carry no colours)


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _capsule_poses(segments: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segments (L, 2, 3) → lengths (L,), translations (L, 3) and the unit quaternions (L, 4),
    xyzw, turning +z onto each segment (all vectorised: one log call, no per-capsule objects)."""
    start, end = segments[:, 0], segments[:, 1]
    d = end - start
    length = np.linalg.norm(d, axis=-1)
    u = d / np.maximum(length, 1e-12)[:, None]
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(np.broadcast_to(z, u.shape), u)
    s = np.linalg.norm(axis, axis=-1)
    angle = np.arctan2(s, u @ z)
    axis = np.where(s[:, None] > 1e-9, axis / np.maximum(s, 1e-12)[:, None], np.array([1.0, 0.0, 0.0]))
    quat = np.concatenate([axis * np.sin(0.5 * angle)[:, None], np.cos(0.5 * angle)[:, None]], -1)
    return length, start, quat


class RerunLogger:
    """Writes a run to a Rerun recording.

    Args:
        path: ``.rrd`` file to write (None: no file).
        spawn: also open a local viewer.
        connect: gRPC URL of a running viewer to stream to (e.g. ``rerun+http://127.0.0.1:9876/proxy``).
        application_id, recording_id: Rerun identifiers.
        enabled: False makes every call a no-op (benchmarks).
        trace_length: samples of end-effector trace kept in ``world/robot/ee_trace`` (bounded so
            that memory and file size stay linear in the run length).
        flush_every: cut the recording into chunks every this many steps. When the only sink is
            the file, this (and the SDK's 1 MiB byte threshold) is the only thing that closes chunks:
            the SDK's 200 ms time tick is turned off, see ``FILE_BATCHER_TICK_S``.
        timeout: s to wait for the sinks at each flush and at :meth:`close` (a viewer that went
            away must not hang the run; the file sink takes far less).

    Memory over long runs (benchmarks/memory.py): the file sink keeps a few KB of metadata per chunk
    in memory for the RRD footer (the chunk manifest) until the file is closed, so resident memory
    grows with the number of chunks written (~3 KB each). With the SDK's default batching a chunk is
    closed per entity on every 200 ms tick, i.e. every 2-3 samples at a real loop's 60-100 ms per
    sample: S2 wrote 6.3 chunks per sample and grew 18 MiB per 1,000 samples. With the tick off there
    is one chunk per entity every ``flush_every`` samples (0.17 chunks per sample at 100; 0.8 MiB per
    1,000 samples, of which 0.5 without the recording).
    """

    #: Batcher time tick (s) for file-only recordings: long enough never to fire, so that chunk
    #: boundaries follow ``flush_every`` (live viewers keep the SDK default, 200 ms, for latency).
    FILE_BATCHER_TICK_S = 1e6

    def __init__(self, path: str | Path | None = "run.rrd", spawn: bool = False, connect: str | None = None,
                 application_id: str = "nnmpc", recording_id: str | None = None, enabled: bool = True,
                 trace_length: int = 400, flush_every: int = 100, timeout: float = 10.0):
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"logger.timeout={timeout!r} is invalid: allowed > 0 s")
        self.timeout = float(timeout)
        self.enabled = bool(enabled)
        self.flush_every = max(int(flush_every), 1)
        self.path = Path(path) if path else None
        self._trace: deque[np.ndarray] = deque(maxlen=max(int(trace_length), 2))
        self._rec = None
        self._flush_warned = False
        if not self.enabled:
            return
        # rerun's allocator (mimalloc) keeps freed pages for a while by default, which reads as slow RSS
        # growth on long runs; returning them at once measured 0.75 against ~2 MiB per 1,000 S2
        # samples. Read when rerun's library loads, so it only applies if rerun is not imported yet.
        os.environ.setdefault("MIMALLOC_PURGE_DELAY", "0")
        import rerun as rr

        self._rr = rr
        # File only: chunks cut by flush_every, not by the clock (see the class docstring).
        batcher = None if (spawn or connect) else rr.ChunkBatcherConfig(flush_tick=self.FILE_BATCHER_TICK_S)
        self._rec = rr.RecordingStream(application_id, recording_id=recording_id, send_properties=False,
                                       batcher_config=batcher)
        self._blueprint_sent = False
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(str(self.path))
        if spawn:
            self._rec.spawn()
        if connect:
            self._rec.connect_grpc(connect)
        self._rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    @staticmethod
    def default_blueprint():
        """The layout used when nobody sends one: the 3D scene, the viewer's own views for the rest."""
        import rerun.blueprint as rrb  # lazy, as ``rr`` in __init__

        return rrb.Blueprint(rrb.Spatial3DView(origin="world", name="scene (z up)"), auto_layout=True,
                             auto_views=True, collapse_panels=True)

    def send_blueprint(self, blueprint) -> None:
        """Make ``blueprint`` (a ``rerun.blueprint.Blueprint``, e.g. from
        :func:`nnmpc.viz.blueprint.build_blueprint`) the recording's default and active layout.
        Without a call before the first :meth:`set_step`, :meth:`default_blueprint` is sent."""
        if self._rec is None:
            return
        self._rec.send_blueprint(blueprint, make_active=True, make_default=True)
        self._blueprint_sent = True

    # --- time -------------------------------------------------------------------------------
    def set_step(self, step: int, sim_time: float) -> None:
        """Put what follows at sample ``step`` (sim_time s); cuts a chunk every ``flush_every``."""
        if self._rec is None:
            return
        if not self._blueprint_sent:
            self.send_blueprint(self.default_blueprint())
        if step > 0 and step % self.flush_every == 0:
            self.flush()
        self._rec.set_time("step", sequence=int(step))
        self._rec.set_time("sim_time", duration=float(sim_time))

    # --- static scene -----------------------------------------------------------------------
    def log_desired_path(self, points: ArrayLike) -> None:
        """Static desired path, points (P, 3) m."""
        if self._rec is None:
            return
        self._rec.log("world/desired/path", self._rr.LineStrips3D([_np(points)], colors=[[60, 180, 60]], radii=[0.005]),
                      static=True)

    def log_box(self, name: str, center: ArrayLike, half_extents: ArrayLike, static: bool = True) -> None:
        """An axis-aligned box obstacle (centre (3,), half extents (3,), m)."""
        if self._rec is None:
            return
        self._rec.log(f"world/obstacles/{name}",
                      self._rr.Boxes3D(centers=[_np(center)], half_sizes=[_np(half_extents)],
                                       colors=[[220, 80, 60]], fill_mode="solid"), static=static)

    def log_sphere(self, name: str, center: ArrayLike, radius: float, static: bool = False) -> None:
        """A sphere obstacle at the current time (centre (3,), radius m), translucent with a wire
        frame, so that its forecast (``world/prediction/<name>``) shows inside it."""
        if self._rec is None:
            return
        self._rec.log(f"world/obstacles/{name}",
                      self._rr.Ellipsoids3D(centers=[_np(center)], half_sizes=[[radius] * 3],
                                            colors=[[230, 150, 40, 70]], line_radii=[0.002],
                                            fill_mode="transparentfillmajorwireframe"), static=static)

    def log_mesh(self, entity: str, path: str | Path, transform: ArrayLike, scale: ArrayLike = (1.0, 1.0, 1.0),
                 color: Sequence[int] = MESH_COLOR) -> None:
        """A mesh file (STL, OBJ, glTF; read by the viewer) at ``entity``, static, placed in its
        parent's frame by ``transform`` (4, 4) (parent frame from mesh frame) with per-axis vertex
        ``scale`` (3,)."""
        if self._rec is None:
            return
        m = _np(transform).reshape(4, 4)
        mat = m[:3, :3] @ np.diag(_np(scale).reshape(3))
        self._rec.log(entity, self._rr.Asset3D(path=str(path), albedo_factor=list(color)),
                      self._rr.Transform3D(translation=m[:3, 3], mat3x3=mat), static=True)

    def log_poses(self, entities: Sequence[str], rotations: ArrayLike, translations: ArrayLike,
                  static: bool = False) -> None:
        """Rigid poses of ``entities`` (their frames in the parent's): rotations (L, 3, 3),
        translations (L, 3) m; the meshes under each entity move with it."""
        if self._rec is None:
            return
        rot, pos = _np(rotations).reshape(-1, 3, 3), _np(translations).reshape(-1, 3)
        if len(rot) != len(entities) or len(pos) != len(entities):
            raise ValueError(f"log_poses: {len(entities)} entities, {len(rot)} rotations, {len(pos)} translations")
        for entity, r, t in zip(entities, rot, pos, strict=True):
            self._rec.log(entity, self._rr.Transform3D(translation=t, mat3x3=r), static=static)

    # --- per sample -------------------------------------------------------------------------
    def log_robot(self, segments: ArrayLike, radii: float | ArrayLike, ee: ArrayLike | None = None) -> None:
        """Collision capsules (C, 2, 3) m (several per link allowed), their radii (C,) m or one
        radius for all, and the end effector (3,) m (default: the last capsule's end)."""
        if self._rec is None:
            return
        seg = _np(segments)
        length, start, quat = _capsule_poses(seg)
        r = _np(radii).reshape(-1)
        if r.size not in (1, len(length)):
            raise ValueError(f"log_robot: {r.size} radii for {len(length)} capsules (give one or one per capsule)")
        r = np.broadcast_to(r, (len(length),))
        self._rec.log("world/robot/links", self._rr.Capsules3D(
            lengths=length, radii=r, translations=start, quaternions=quat, colors=[[90, 140, 230]]))
        p = seg[-1, 1] if ee is None else _np(ee)
        self._rec.log("world/robot/ee", self._rr.Points3D([p], radii=[0.01], colors=[[255, 255, 255]]))
        self._trace.append(p)
        self._rec.log("world/robot/ee_trace", self._rr.LineStrips3D([np.stack(self._trace)], colors=[[30, 60, 160]],
                                                                        radii=[0.003]))

    def log_point(self, entity: str, point: ArrayLike, radius: float = 0.015,
                  color: Sequence[int] = (80, 200, 80)) -> None:
        if self._rec is None:
            return
        self._rec.log(entity, self._rr.Points3D([_np(point)], radii=[radius], colors=[list(color)]))

    def log_strip(self, entity: str, points: ArrayLike, color: Sequence[int] = (255, 140, 0),
                  markers: float | None = None) -> None:
        """A polyline (P, 3) m, e.g. a predicted path over the horizon; ``markers``: also a point
        of this radius (m) at each vertex (one row: LineStrips3D and Points3D together)."""
        if self._rec is None:
            return
        p = _np(points)
        strip = self._rr.LineStrips3D([p], colors=[list(color)], radii=[0.004])
        if markers is None:
            self._rec.log(entity, strip)
        else:
            self._rec.log(entity, strip, self._rr.Points3D(p, radii=[markers], colors=[list(color)]))

    def log_series_style(self, group: str, name: str, names: Sequence[str],
                         colors: Sequence[Sequence[int]] | None = None, width: float | None = None) -> None:
        """Static legend names (and colours, line width) of the series ``plots/<group>/<name>``,
        one per entry of its vector."""
        if self._rec is None:
            return
        self._rec.log(f"plots/{group}/{name}", self._rr.SeriesLines(
            names=list(names), colors=None if colors is None else [list(c) for c in colors],
            widths=None if width is None else [float(width)] * len(names)), static=True)

    def log_scalars(self, group: str, values: Mapping[str, float | ArrayLike]) -> None:
        """Time series ``plots/<group>/<name>``; a vector value logs one series per entry."""
        if self._rec is None:
            return
        for name, value in values.items():
            v = _np(value).reshape(-1)
            v = np.where(np.isfinite(v), v, np.nan)
            self._rec.log(f"plots/{group}/{name}", self._rr.Scalars(v))

    def log_contacts(self, points: ArrayLike, force: float, self_contact: bool = False) -> None:
        """A simulated plant's contacts of this sample (MuJoCo): the arm–obstacle contact points
        (C, 3) m as red points at ``world/contacts`` (C = 0, or NaN rows: none, the points are
        cleared), the peak contact force N as the series ``plots/contact/force_N`` and the
        self-contact flag as ``plots/contact/self``."""
        if self._rec is None:
            return
        p = _np(points).reshape(-1, 3)
        p = p[np.isfinite(p).all(-1)]
        if len(p):
            self._rec.log("world/contacts", self._rr.Points3D(p, radii=[0.012], colors=[[230, 30, 30]]))
        else:
            self._rec.log("world/contacts", self._rr.Clear(recursive=False))
        self._rec.log("plots/contact/force_N", self._rr.Scalars([float(force)]))
        self._rec.log("plots/contact/self", self._rr.Scalars([float(self_contact)]))

    def log_event(self, text: str, level: str = "WARN") -> None:
        """A text event on the timeline (``events``)."""
        if self._rec is None:
            return
        self._rec.log("events", self._rr.TextLog(text, level=level))

    def flush(self) -> None:
        """Write what is buffered to the sinks now (the file is readable up to here), waiting at most
        ``timeout`` s: a sink that does not take the data in time (a viewer gone away) is reported
        once as a warning and the run goes on."""
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=self.timeout)
        except Exception as exc:  # rerun raises its own error types on a timeout
            if not self._flush_warned:
                log.warning("recording: a sink did not take the data within %g s (%s); the run goes on", self.timeout,
                            exc)
                self._flush_warned = True

    def close(self) -> None:
        """Flush and finish the recording (the file is valid after this)."""
        if self._rec is None:
            return
        try:
            self._rec.flush(timeout_sec=self.timeout)
        finally:
            rec, self._rec = self._rec, None
            rec.disconnect()

    def __enter__(self) -> RerunLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
