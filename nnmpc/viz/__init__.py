"""Visualisation: the Rerun recording of a run, its layout, reading it back, serving it to a browser."""

from nnmpc.viz.labels import JointLabels
from nnmpc.viz.recording import EntityInfo, Recording, read_recording
from nnmpc.viz.rerun_logger import RerunLogger

__all__ = ["EntityInfo", "JointLabels", "Recording", "RerunLogger", "read_recording"]
