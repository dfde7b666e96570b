"""RerunLogger keeps bounded state over a long run (issue 6): the file sink holds metadata per chunk
for the RRD footer until the file closes, so the number of chunks must follow ``flush_every``, not
the wall clock."""

from __future__ import annotations

import math
import time

import numpy as np

from nnmpc.viz import RerunLogger


def _log_samples(lg: RerunLogger, n: int, pause_s: float) -> None:
    rng = np.random.default_rng(0)
    lg.log_desired_path(rng.normal(size=(50, 3)))
    lg.log_box("cube_a", [0.3, -0.2, 0.2], [0.07] * 3)
    for k in range(n):
        lg.set_step(k, 0.5 * k)
        seg = rng.normal(size=(4, 2, 3))
        lg.log_robot(seg, 0.04, seg[-1, 1])
        lg.log_point("world/desired/point", rng.normal(size=3))
        lg.log_strip("world/prediction/ee", rng.normal(size=(6, 3)))
        lg.log_scalars("joints", {"theta": rng.normal(size=4)})
        lg.log_scalars("tracking", {"D_P": float(rng.random())})
        time.sleep(pause_s)  # a real sample takes 60-100 ms: several SDK ticks would pass


def test_chunks_follow_flush_every_not_the_clock(tmp_path):
    from rerun.chunk import RrdReader

    n, every, pause = 150, 50, 0.01  # 1.5 s of samples: ~8 ticks of the SDK's default 200 ms batcher
    lg = RerunLogger(tmp_path / "run.rrd", flush_every=every, trace_length=20)
    _log_samples(lg, n, pause)
    assert len(lg._trace) == 20  # the EE trace is bounded by trace_length
    lg.close()
    chunks: dict[str, int] = {}
    rows: dict[str, int] = {}
    for chunk in RrdReader(tmp_path / "run.rrd").stream():
        path = str(chunk.entity_path)
        if chunk.is_static or not path.startswith(("/world", "/plots")):
            continue
        chunks[path] = chunks.get(path, 0) + 1
        rows[path] = rows.get(path, 0) + chunk.num_rows
    temporal = ["/world/robot/links", "/world/robot/ee", "/world/robot/ee_trace", "/world/desired/point",
                "/world/prediction/ee", "/plots/joints/theta", "/plots/tracking/D_P"]
    for entity in temporal:
        assert rows.get(entity) == n, (entity, rows.get(entity))
        # one chunk per flush (+1 for the tail closed by close()), whatever the wall time
        assert chunks[entity] <= math.ceil(n / every) + 1, (entity, chunks[entity])


def test_capsule_quaternions_turn_z_onto_each_segment():
    from nnmpc.viz.rerun_logger import _capsule_poses

    g = np.random.default_rng(0)
    seg = g.normal(size=(50, 2, 3))
    seg[0, 1] = seg[0, 0] + [0, 0, 0.3]  # along +z
    seg[1, 1] = seg[1, 0] - [0, 0, 0.3]  # along -z
    length, start, q = _capsule_poses(seg)
    x, y, z, w = q.T
    # the rotated +z axis: third column of the rotation matrix of q
    rz = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], -1)
    d = seg[:, 1] - seg[:, 0]
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0) and np.allclose(length, np.linalg.norm(d, axis=-1))
    assert np.allclose(rz * length[:, None], d) and np.allclose(start, seg[:, 0])
