"""NMPC solvers (docs/model.md#nmpc): one class per optimizer over :class:`~nnmpc.mpc.solvers.base.Solver`,
each with its own ``conf/solver/<name>.yaml``."""

from nnmpc.mpc.solvers.base import Optimum, Solver, SquashedSolver
from nnmpc.mpc.solvers.bfgs import BFGS
from nnmpc.mpc.solvers.casadi_nlp import CasadiSolver
from nnmpc.mpc.solvers.codegen import CodegenGaussNewton
from nnmpc.mpc.solvers.compiled import CompiledProjectedNewton
from nnmpc.mpc.solvers.compiled_gauss_newton import CompiledProjectedGaussNewton
from nnmpc.mpc.solvers.first_order import LBFGS, Adam
from nnmpc.mpc.solvers.gauss_newton import ProjectedGaussNewton
from nnmpc.mpc.solvers.mppi import MPPI
from nnmpc.mpc.solvers.newton import SquashedNewton
from nnmpc.mpc.solvers.pnewton import ProjectedNewton
from nnmpc.mpc.solvers.slsqp import SLSQP

__all__ = [
    "BFGS",
    "LBFGS",
    "MPPI",
    "SLSQP",
    "Adam",
    "CasadiSolver",
    "CodegenGaussNewton",
    "CompiledProjectedGaussNewton",
    "CompiledProjectedNewton",
    "Optimum",
    "ProjectedGaussNewton",
    "ProjectedNewton",
    "Solver",
    "SquashedNewton",
    "SquashedSolver",
]
