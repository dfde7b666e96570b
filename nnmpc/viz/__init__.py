"""Visualisation: the Rerun recording of a run."""

from nnmpc.viz.rerun_logger import RerunLogger

__all__ = ["RerunLogger"]
