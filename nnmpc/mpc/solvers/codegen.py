"""Projected Gauss–Newton in generated C (``solver=pgn_codegen``; docs/model.md#codegen).

The solve of :mod:`~nnmpc.mpc.solvers.gauss_newton` is bound by the number of torch ops, not by
arithmetic: a few hundred thousand floating-point operations, spent as thousands of dispatches of a
few µs each. Here the cost and the pieces of its gradient and Gauss–Newton Hessian are CasADi
expressions (:class:`~nnmpc.mpc.solvers.codegen_problem.GaussNewtonFunctions`) generated as C,
compiled once per problem layout with the machine's C compiler, and the whole iteration runs in C
(``pgn_loop.c``): one call per solve, the rows one after another.

- Online adaptation needs no rebuild: the model's weights, its adapted output layers, the
  disturbance offsets and the problem data are the parameter vector p, packed at every solve.
- The iteration is the projected Levenberg–Marquardt of ``pgn_loop.c``: the free set and the
  Newton-decrement stop test of ``pgn``, one damped candidate per iteration evaluated with its
  derivatives (in C a candidate costs as much as its arithmetic, so one good step beats K
  parallel ones), the same ratio test and damping rules. Same options as ``pgn``
  (:class:`CodegenOptions`: ``damping_factors`` is not used).
- Libraries are cached on disk by the hash of their source (``NNMPC_CODEGEN_CACHE``, default
  ``~/.cache/nnmpc/codegen``), so a layout compiles once per machine.
- Without a C compiler, without casadi, for a model or cost term CasADi does not pose (only
  :class:`~nnmpc.predictors.joint_mlp.JointMLPPredictor` and the terms of
  :mod:`nnmpc.mpc.costs` but the tool-orientation term), or for a layout too large to compile
  quickly (``max_instructions``: the paper's arm at N_P = 5, N_C = 2 is 51k instructions and
  builds in about 6 s; the Panda's N_P = 10, N_C = 3 is millions), the solver logs a warning
  once and solves with the torch ``pgn`` it derives from.

Shapes: R rows (problems × starts), d = N_C·n decision variables x = u / u_max ∈ [−1, 1]^d.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch

from nnmpc.mpc.objective import Evaluation, SolveResult, fallback_plan
from nnmpc.mpc.rollout import MPCProblem, Prediction
from nnmpc.mpc.solvers.casadi_nlp import CasadiNMPC
from nnmpc.mpc.solvers.gauss_newton import GaussNewtonOptions, ProjectedGaussNewton
from nnmpc.params import gt, int_ge

__all__ = ["CodegenGaussNewton", "CodegenLayout", "CodegenLibrary", "CodegenOptions", "codegen_cache"]

log = logging.getLogger(__name__)

_F64 = torch.float64
_LOOP = "pgn_loop.c"
_FUNCTIONS = ("nnmpc_der", "nnmpc_fields", "nnmpc_segments")
_DMAX = 64  # pgn_loop.c's bound on d
#: position-independent code whose internal calls may be inlined (no interposition), and libm
#: calls without errno (the generated code never reads it)
_CFLAGS = ("-fPIC", "-fno-semantic-interposition", "-fno-math-errno")
#: s, the longest a compile may take before the solver gives up on the layout
COMPILE_TIMEOUT_S = 300


def codegen_cache() -> Path:
    """Where compiled libraries are kept: ``$NNMPC_CODEGEN_CACHE`` or ``~/.cache/nnmpc/codegen``."""
    env = os.environ.get("NNMPC_CODEGEN_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "nnmpc" / "codegen"


@dataclass(frozen=True)
class CodegenOptions(GaussNewtonOptions):
    """:class:`~nnmpc.mpc.solvers.gauss_newton.GaussNewtonOptions` with the defaults of the C loop
    (one candidate per iteration: more, cheaper iterations, and a lighter first damping; chosen on
    30 perturbed S2 problems, ``benchmarks/solver.py --codegen-tune``, not on the reported ones)."""

    max_iter: Annotated[int, int_ge(0)] = 8
    extra_iter: Annotated[int, int_ge(0)] = 8
    initial_damping: Annotated[float, gt(0)] = 1e-2


@dataclass(frozen=True)
class CodegenLayout:
    """What the Python side needs of a compiled layout (kept beside the library as JSON).

    d, n_params: the sizes of x and p; offsets: each parameter block's offset in p; names: the
    cost terms (the rows of the terms output); n_capsules, n_pairs: C and C·M; sizes: the four
    field outputs' sizes; sz_w, sz_iw: the generated functions' work sizes; geometry: N_P, C, K,
    the offsets of the box centres and half extents in p (the C loop's segment parameters), the
    number of field values N_F and of H_F's structural nonzeros; pattern: H_F's CCS column starts
    (N_F + 1) and rows."""

    d: int
    n_params: int
    offsets: dict[str, int]
    names: list[str]
    n_capsules: int
    n_pairs: int
    sizes: list[int]
    sz_w: int
    sz_iw: int
    geometry: list[int]
    pattern: list[int]


def _layout_digest(objective: Any, u_max: np.ndarray, n_spheres: int, n_boxes: int, compiler: str,
                   opt_level: str) -> str:
    """The cache key of a layout: what the generated code depends on (the model's shape, N_P,
    N_C, the obstacle layout, the cost constants, the kinematics, u_max), the generator's own
    source, casadi's version and the compiler flags; not the weights, offsets or problem data."""
    from nnmpc.mpc.solvers.casadi_nlp import import_casadi, layout_key

    digest = hashlib.sha256(repr(layout_key(objective, n_spheres, n_boxes)).encode())
    digest.update(np.asarray(u_max, dtype=np.float64).tobytes())
    package = resources.files("nnmpc.mpc.solvers")
    for name in ("casadi_nlp.py", "codegen_problem.py", _LOOP):
        digest.update(package.joinpath(name).read_bytes())
    digest.update(f"{import_casadi().__version__} {compiler} {opt_level}".encode())
    return digest.hexdigest()[:24]


class CodegenLibrary:
    """The compiled functions of one layout, called through ctypes; built, generated and compiled
    only when the cache does not hold them.

    Args:
        objective: the NMPC objective.
        u_max: (n,) input bounds.
        n_spheres, n_boxes: the obstacle layout.
        compiler: the C compiler (``cc``; looked up on PATH).
        opt_level: its optimisation flag (``-Og``: two thirds of ``-O1``'s compile time at its
            speed, and a third of ``-O2``'s for 85 % of its speed, on the paper's arm).
        max_instructions: the largest derivative function compiled (CasADi instructions; the
            compile time grows faster than its size: the paper arm's 51k take about 5 s at -Og,
            the Panda's N_P = 10, N_C = 3 layout has millions). Larger layouts raise ``RuntimeError`` (remembered in the
            cache, so that the next run does not pose them again).

    Attributes: ``layout`` (:class:`CodegenLayout`), ``path`` (the library), ``compiled`` (this
    call compiled it). Raises ``RuntimeError`` when the compiler is missing or fails, ``TypeError``
    for a model or cost term CasADi does not pose.
    """

    def __init__(self, objective: Any, u_max: np.ndarray, n_spheres: int, n_boxes: int, compiler: str = "cc",
                 opt_level: str = "-Og", max_instructions: int = 300_000):
        d = objective.control_horizon * objective.n_joints
        if d > _DMAX:
            raise RuntimeError(f"pgn_codegen: d = {d} decision variables, at most {_DMAX}")
        cc = shutil.which(compiler)
        if cc is None:
            raise RuntimeError(f"pgn_codegen: no C compiler {compiler!r} on PATH")
        digest = _layout_digest(objective, u_max, n_spheres, n_boxes, compiler, opt_level)
        self.path = codegen_cache() / f"nnmpc_pgn_{digest}.so"
        meta = self.path.with_suffix(".json")
        too_large = self.path.with_suffix(".too_large")
        size = int(too_large.read_text()) if too_large.exists() else 0
        self.compiled = False
        if size <= max_instructions and not (self.path.exists() and meta.exists()):
            log.info("pgn_codegen: generating and compiling the solver for %d sphere(s) and %d box(es) "
                     "(once per layout and machine, cached in %s)", n_spheres, n_boxes, self.path.parent)
            size = self._build(objective, u_max, n_spheres, n_boxes, cc, opt_level, meta, max_instructions)
            self.compiled = not size
        if size > max_instructions:
            raise RuntimeError(f"pgn_codegen: this layout's derivative function has {size} instructions, "
                               f"more than solver.max_instructions={max_instructions} (too slow to compile)")
        self.layout = CodegenLayout(**json.loads(meta.read_text()))
        self.sizes = np.asarray(self.layout.sizes, dtype=np.int64)
        # PyDLL: calls hold the GIL (the C loop keeps its layout in static variables: one solve at a time)
        lib = ctypes.PyDLL(str(self.path))
        self._solve = lib.nnmpc_solve
        self._solve.restype = ctypes.c_int
        self._solve.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 20
        self._lib = lib
        self._w = np.zeros(max(self.layout.sz_w, 1))
        self._iw = np.zeros(max(self.layout.sz_iw, 1), dtype=np.int64)
        self._geometry = np.asarray(self.layout.geometry, dtype=np.int64)
        steps_caps = self.layout.geometry[0] * self.layout.geometry[1]
        self._ends = np.zeros(max(6 * steps_caps, 1))
        self._held = np.zeros(max(steps_caps * self.layout.geometry[2] * CasadiNMPC.HELD_PER_PAIR, 1))
        n_f, nnz = self.layout.geometry[5], self.layout.geometry[6]
        self._pattern = np.asarray(self.layout.pattern, dtype=np.int64)
        self._scratch = np.zeros(n_f + 2 * n_f * self.layout.d + nnz)
        self._row_used = np.zeros(max(n_f, 1), dtype=np.uint8)
        # the addresses of the buffers that live as long as the library
        self._fixed = [a.ctypes.data for a in (self.sizes, self._geometry, self._ends, self._held, self._pattern,
                                               self._scratch, self._row_used, self._iw, self._w)]

    def gauss_newton(self, x: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """J, g (d,) and H (d, d) of the compiled loop at x (d,) for parameters p (n_params,)
        (what each iteration evaluates; for tests)."""
        d = self.layout.d
        x, p = (np.ascontiguousarray(a, dtype=np.float64) for a in (x, p))
        f, g, h = np.zeros(1), np.zeros(d), np.zeros((d, d))
        setup, call = self._lib.nnmpc_setup, self._lib.nnmpc_gauss_newton
        setup.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 8
        call.argtypes = [ctypes.c_void_p] * 5
        if setup(d, *self._fixed[1:]) or call(x.ctypes.data, p.ctypes.data, f.ctypes.data, g.ctypes.data,
                                              h.ctypes.data):
            raise RuntimeError("pgn_codegen: the compiled evaluation failed")
        return float(f[0]), g, h

    def _build(self, objective: Any, u_max: np.ndarray, n_spheres: int, n_boxes: int, cc: str, opt_level: str,
               meta: Path, max_instructions: int) -> int:
        """Pose, generate and compile the layout; write the library and its layout JSON. Returns 0,
        or the size of a derivative function beyond ``max_instructions`` (not compiled; noted
        in the cache)."""
        from nnmpc.mpc.solvers.codegen_problem import GaussNewtonFunctions

        functions = GaussNewtonFunctions(objective, u_max, n_spheres, n_boxes)
        ca_functions = functions.functions
        size = int(ca_functions[0].n_instructions())
        if size > max_instructions:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.with_suffix(".too_large").write_text(str(size))
            return size
        sources = {name + ".c": _generate(f, name) for name, f in zip(_FUNCTIONS, ca_functions, strict=True)}
        sources[_LOOP] = resources.files("nnmpc.mpc.solvers").joinpath(_LOOP).read_text()
        nmpc = functions.nmpc
        layout = CodegenLayout(functions.n_decision, functions.n_params,
                               {k: b.offset for k, b in nmpc.blocks.items()}, list(nmpc.names), nmpc.n_capsules,
                               functions.n_pairs, list(functions.n_fields),
                               max(int(f.sz_w()) for f in ca_functions), max(int(f.sz_iw()) for f in ca_functions),
                               [nmpc.n_p, nmpc.n_capsules, functions.n_boxes, nmpc.blocks["box_centers"].offset,
                                nmpc.blocks["box_half_extents"].offset, functions.n_field_values,
                                len(functions.curvature_pattern[1])],
                               [*functions.curvature_pattern[0], *functions.curvature_pattern[1]])
        _compile(cc, sources, opt_level, self.path)
        tmp = meta.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(dataclasses.asdict(layout)))
        os.replace(tmp, meta)
        return 0

    def solve(self, x: np.ndarray, p: np.ndarray, starts: int, options: np.ndarray) -> dict[str, np.ndarray]:
        """Solve B problems from S starts each: x (B·S, d) problem-major, p (B, n_params). Returns
        x, f, iterations, converged, evaluations (B·S,), best (B,) (each problem's best start) and
        the fields at the best starts (B, size each)."""
        problems = p.shape[0]
        rows = problems * starts
        x = np.ascontiguousarray(x, dtype=np.float64).copy()
        p = np.ascontiguousarray(p, dtype=np.float64)
        out: dict[str, np.ndarray] = {"f": np.empty(rows), "iterations": np.empty(rows, dtype=np.int64),
                                      "converged": np.empty(rows, dtype=np.int32),
                                      "evaluations": np.empty(rows, dtype=np.int64),
                                      "best": np.empty(problems, dtype=np.int64)}
        fields = [np.empty((problems, int(s))) for s in self.sizes]
        args = [problems, starts, self.layout.d, self.layout.n_params, options.ctypes.data, x.ctypes.data,
                p.ctypes.data, *(out[k].ctypes.data for k in ("f", "iterations", "converged", "evaluations", "best")),
                *(a.ctypes.data for a in fields), *self._fixed]
        code = self._solve(*args)
        if code != 0:
            raise RuntimeError(f"pgn_codegen: the compiled solve returned {code}")
        out["x"] = x
        out["theta"], out["ee"], out["distances"], out["terms"] = fields
        return out


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A float64 numpy view (or copy) of a tensor."""
    t = t.detach()
    if t.dtype != _F64 or t.device.type != "cpu":
        t = t.to(device="cpu", dtype=_F64)
    return t.numpy()


def _generate(function: Any, name: str) -> str:
    """The C source of one CasADi function (its internal symbols prefixed by ``name``)."""
    from nnmpc.mpc.solvers.casadi_nlp import import_casadi

    ca = import_casadi()
    with tempfile.TemporaryDirectory() as tmp:
        gen = ca.CodeGenerator(name + ".c", {"with_header": False})
        gen.add(function)
        gen.generate(tmp + os.sep)
        return (Path(tmp) / (name + ".c")).read_text()


def _compile(cc: str, sources: dict[str, str], opt_level: str, target: Path) -> None:
    """Compile the sources in parallel and link them into ``target`` (written atomically)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        objects, procs = [], []
        for name, text in sources.items():
            src = Path(tmp) / name
            src.write_text(text)
            obj = src.with_suffix(".o")
            objects.append(str(obj))
            procs.append(subprocess.Popen([cc, opt_level, *_CFLAGS, "-c", str(src), "-o", str(obj)],
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        errors = []
        for proc in procs:
            try:
                _, err = proc.communicate(timeout=COMPILE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                for other in procs:
                    other.kill()
                raise RuntimeError(f"pgn_codegen: compiling took more than {COMPILE_TIMEOUT_S} s") from None
            if proc.returncode != 0:
                errors.append(err)
        if errors:
            raise RuntimeError("pgn_codegen: compiling failed: " + errors[0][-2000:])
        lib = Path(tmp) / target.name
        done = subprocess.run([cc, "-shared", "-o", str(lib), *objects, "-lm"], capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError("pgn_codegen: linking failed: " + done.stderr[-2000:])
        os.replace(lib, target)


class CodegenGaussNewton(ProjectedGaussNewton):
    """Projected Gauss–Newton in generated C (see the module docstring).

    Args (besides :class:`~nnmpc.mpc.solvers.gauss_newton.ProjectedGaussNewton`'s; options are
    :class:`CodegenOptions`; ``multi_start`` defaults to 1, the warm start: one start of the C loop
    reaches pgn's cost from two on the tuning problems, ``benchmarks/solver.py --codegen-tune``):
        compiler: the C compiler.
        opt_level: its optimisation flag.
        max_instructions: the largest layout compiled (:class:`CodegenLibrary`); larger ones
            solve with pgn.
    """

    name = "pgn_codegen"
    Options = CodegenOptions

    def __init__(self, objective: Any, u_max: float | torch.Tensor, multi_start: int = 1, seed: int = 0,
                 dtype: torch.dtype = torch.float64, compiler: str = "cc", opt_level: str = "-Og",
                 max_instructions: int = 300_000, options: CodegenOptions | None = None, **values: Any):
        from nnmpc.params import options_from

        opts = options_from(CodegenOptions, options, values, "solver.")
        super().__init__(objective, u_max, multi_start, seed, dtype, options=opts)
        self.compiler, self.opt_level, self.max_instructions = str(compiler), str(opt_level), int(max_instructions)
        self._layouts: dict[tuple[int, int], CodegenLibrary | None] = {}
        self._u_max_np = self.u_max.detach().to(_F64).cpu().numpy()
        self._options = np.array([opts.max_iter, opts.extra_iter, opts.tol, opts.gtol, opts.initial_damping,
                                  opts.curvature_floor, opts.extra_tol], dtype=np.float64)

    def library(self, problem: MPCProblem) -> CodegenLibrary | None:
        """The compiled library of ``problem``'s obstacle layout, or None (then the torch path;
        the reason is logged once per layout)."""
        obs = problem.obstacles
        key = (0 if obs.sphere_centers is None else obs.sphere_centers.shape[2],
               0 if obs.box_centers is None else obs.box_centers.shape[1])
        if key not in self._layouts:
            try:
                self._layouts[key] = CodegenLibrary(self.objective, self.u_max.detach().cpu().numpy(), *key,
                                                    compiler=self.compiler, opt_level=self.opt_level,
                                                    max_instructions=self.max_instructions)
            except (ImportError, TypeError, RuntimeError, OSError) as exc:
                reason = str(exc).removeprefix(f"{self.name}: ")
                log.warning("%s: no compiled solver for %d sphere(s) and %d box(es) (%s); solving with the torch "
                            "pgn instead", self.name, *key, reason)
                self._layouts[key] = None
        return self._layouts[key]

    def solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None = None) -> SolveResult:
        """:meth:`Solver.solve <nnmpc.mpc.solvers.base.Solver.solve>`: in C where the layout is
        compiled (no torch ops but packing and the result), else pgn's solve."""
        if self.library(problem) is None:
            return super().solve(problem, previous_plan)
        with torch.no_grad():
            return self._solve(problem, previous_plan)

    def _solve(self, problem: MPCProblem, previous_plan: torch.Tensor | None) -> SolveResult:
        lib = self.library(problem)
        if lib is None:
            return super()._solve(problem, previous_plan)
        start = time.perf_counter()
        batch, starts = problem.batch_size, self.multi_start
        out = lib.solve(self._starts(previous_plan, batch), self.pack(problem, lib.layout), starts, self._options)
        best = np.arange(batch) * starts + out["best"]
        device = problem.theta.device
        # u = u_max x (the C loop keeps x in [-1, 1]), and the inputs held over the horizon
        plan_np = out["x"][best].reshape(batch, self.objective.control_horizon, -1) * self._u_max_np
        held = plan_np[:, np.minimum(np.arange(self.objective.horizon), plan_np.shape[1] - 1)]
        plan, inputs = (torch.from_numpy(a).to(dtype=self.dtype, device=device) for a in (plan_np, held))
        evaluation = self._evaluation(problem, out, lib.layout, plan, inputs)
        iterations = torch.from_numpy(out["iterations"].reshape(batch, starts).sum(1)).to(device)
        converged = torch.from_numpy(out["converged"][best].astype(bool)).to(device)
        evaluations = int(out["evaluations"].reshape(batch, starts).sum(1).max(initial=0))
        if not np.isfinite(out["f"][best]).all():  # the base class's fallback
            return self._result(problem.to(dtype=self.dtype), plan, previous_plan, iterations, converged, evaluations,
                                start, evaluation)
        # every row is finite and inside the box (the C loop clips every iterate)
        return SolveResult(u=plan[:, 0].clone(), plan=plan, prediction=evaluation.prediction, cost=evaluation.total,
                           terms=evaluation.terms, iterations=iterations, evaluations=evaluations,
                           solve_time=time.perf_counter() - start, converged=converged,
                           fallback=torch.zeros(batch, dtype=torch.bool, device=device),
                           status="ok" if bool(converged.all()) else "max_iter", method=self.name)

    def _starts(self, previous_plan: torch.Tensor | None, batch: int) -> np.ndarray:
        """The starts x (B·S, d) of :meth:`Solver.starts <nnmpc.mpc.solvers.base.Solver.starts>`
        (the shifted previous plan made safe, zero input, then random starts), in numpy for S ≤ 2."""
        n_c, n = self.objective.control_horizon, self.objective.n_joints
        if self.multi_start > 2 or (previous_plan is not None and previous_plan.device.type != "cpu"):
            warm = fallback_plan(previous_plan, self.plan_shape(batch), self.u_max, self.dtype)
            return self.starts(warm).detach().to(_F64).cpu().numpy()
        if previous_plan is None or tuple(previous_plan.shape) != (batch, n_c, n):
            z0 = np.zeros((batch, n_c * n))
        else:
            plan = _numpy(previous_plan)
            z = np.empty((batch, n_c, n))
            z[:, :-1] = plan[:, 1:]
            z[:, -1] = plan[:, -1]
            z /= self._u_max_np
            np.clip(z, -1.0, 1.0, out=z)  # ±inf → ±1
            z[np.isnan(z)] = 0.0
            z0 = z.reshape(batch, n_c * n)
        if self.multi_start == 1:
            return np.ascontiguousarray(z0)
        return np.stack([z0, np.zeros_like(z0)], 1).reshape(batch * 2, n_c * n)

    def pack(self, problem: MPCProblem, layout: Any) -> np.ndarray:
        """p (R, n_params) of R problems, as :meth:`CasadiNMPC.pack
        <nnmpc.mpc.solvers.casadi_nlp.CasadiNMPC.pack>` (tested equal), filled from numpy views:
        the hidden layers (scaling folded in) are recomputed only when the model's tensors change.
        ``layout``: a :class:`CodegenLayout` (or anything with its ``offsets`` and ``n_params``)."""
        model: Any = self.objective.model
        rows = problem.batch_size
        obs = problem.obstacles
        version = tuple((id(t), t._version) for t in (model.W1, model.b1, model.in_scale, model.in_offset))
        if getattr(self, "_hidden_version", None) != version:
            with torch.no_grad():
                w_eff = model.W1.to(_F64) / model.in_scale.to(_F64).unsqueeze(1)
                b_eff = model.b1.to(_F64) - (w_eff * model.in_offset.to(_F64).unsqueeze(1)).sum(-1)
            self._hidden = torch.cat([w_eff.reshape(1, -1), b_eff.reshape(1, -1)], 1)
            self._hidden_version = version
        radii, halves = obs.sphere_radii, obs.box_half_extents
        parts: dict[str, torch.Tensor | None] = {
            "theta": problem.theta, "theta_prev": problem.theta_prev, "u_prev": problem.u_prev,
            "desired": problem.desired, "sphere_centers": obs.sphere_centers,
            "sphere_radii": None if radii is None else torch.as_tensor(radii).reshape(-1 if radii.dim() == 2 else 1,
                                                                                    radii.shape[-1]),
            "box_centers": obs.box_centers,
            "box_half_extents": None if halves is None else halves.reshape(-1 if halves.dim() == 3 else 1,
                                                                           *halves.shape[-2:]),
            "hidden": self._hidden, "w_out": model.w_out.detach(), "output_offset": problem.output_offset,
            "input_offset": problem.input_offset,
        }
        out = np.zeros((rows, layout.n_params))
        for name, value in parts.items():
            if value is None:
                continue
            first = layout.offsets["w_hidden" if name == "hidden" else name]
            v = _numpy(value)
            size = v[0].size
            v = v.reshape(v.shape[0], size)
            if v.shape[0] not in (1, rows):
                v = np.repeat(v, rows // v.shape[0], axis=0)
            out[:, first: first + size] = v
        return out

    def _evaluation(self, problem: MPCProblem, out: dict[str, np.ndarray], layout: CodegenLayout, plan: torch.Tensor,
                    inputs: torch.Tensor) -> Evaluation:
        """The :class:`Evaluation` of ``plan`` (B, N_C, n), the best starts (``inputs``: held over
        the horizon, (B, N_P, n)), from the fields the C solve returned."""
        def tensor(a: np.ndarray | torch.Tensor) -> torch.Tensor:
            t = torch.from_numpy(a) if isinstance(a, np.ndarray) else a
            same = t.dtype == plan.dtype and t.device == plan.device
            return t if same else t.to(dtype=plan.dtype, device=plan.device)

        b, n_p, n = plan.shape[0], self.objective.horizon, self.objective.n_joints
        f = tensor(out["f"][np.arange(b) * self.multi_start + out["best"]])
        dist = tensor(out["distances"]).view(b, n_p, layout.n_capsules, problem.obstacles.count)
        clearance = dist.flatten(2).amin(-1) if layout.n_pairs else tensor(torch.full((b, n_p), torch.inf))
        prediction = Prediction(tensor(out["theta"]).view(b, n_p, n), tensor(problem.theta),
                                inputs, tensor(out["ee"]).view(b, n_p, 3),
                                tensor(problem.desired).expand(b, -1, -1), dist, clearance)
        terms_flat = tensor(out["terms"]).view(b, -1, n_p)
        return Evaluation(f, {name: terms_flat[:, i] for i, name in enumerate(layout.names)}, prediction)
