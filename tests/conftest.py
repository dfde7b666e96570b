"""Shared test set-up: one torch thread (small-tensor code is 10-250x slower under load with two)."""

import os
import platform
import signal

import pytest
import torch

from nnmpc.cli import install_config_resolvers

install_config_resolvers()  # the configs' ${nnmpc.default:} (tests compose them directly)


def pytest_report_header(config):
    """The machine a run happened on: CPU model and the BLAS torch ships (a failure names it)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    build = torch.__config__.show()
    blas = next((p.split("=", 1)[1] for p in build.replace(",", " ").split() if p.startswith("BLAS_INFO=")), "?")
    lib = next((line.strip(" -") for line in build.splitlines() if "Math Kernel Library" in line or "OpenBLAS" in line),
               "")
    return [f"cpu: {cpu} ({platform.machine()}, {os.cpu_count()} cores)",
            f"torch {torch.__version__}, BLAS {blas}{': ' + lib if lib else ''}"]


@pytest.fixture(autouse=True, scope="session")
def _codegen_cache_in_tmp(tmp_path_factory):
    """solver=pgn_codegen compiles into a temporary cache, not the user's ~/.cache."""
    old = os.environ.get("NNMPC_CODEGEN_CACHE")
    os.environ["NNMPC_CODEGEN_CACHE"] = str(tmp_path_factory.mktemp("codegen"))
    yield
    if old is None:
        os.environ.pop("NNMPC_CODEGEN_CACHE", None)
    else:
        os.environ["NNMPC_CODEGEN_CACHE"] = old


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    torch.set_num_threads(1)
    yield


@pytest.fixture(autouse=True, scope="session")
def _ctrl_c_raises():
    """Ctrl-C raises KeyboardInterrupt, as in a terminal, also when the suite was started in the
    background (a shell's ``&`` or ``nohup`` starts Python with SIGINT ignored)."""
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@pytest.fixture(autouse=True)
def _signal_handlers_restored():
    """Each test leaves SIGINT and SIGTERM as it found them: an in-process ``nnmpc-run`` installs
    its run's handler for the whole process, which would change what a later test's Ctrl-C does."""
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in before.items():
        signal.signal(s, handler)


def planar_chain_urdf(lengths, masses, axis="0 -1 0", name="planar") -> str:
    """A chain of uniform thin rods along local x, joints about `axis`, first joint at the origin."""
    parts = ['<?xml version="1.0"?>', f'<robot name="{name}">', '  <link name="world"/>']
    parent, offset = "world", "0 0 0"
    for i, (l, m) in enumerate(zip(lengths, masses, strict=True), start=1):
        inertia = m * l * l / 12
        parts += [
            f'  <link name="l{i}"><inertial><origin xyz="{l / 2} 0 0"/><mass value="{m}"/>',
            f'    <inertia ixx="0" ixy="0" ixz="0" iyy="{inertia}" iyz="0" izz="{inertia}"/></inertial></link>',
            f'  <joint name="j{i}" type="revolute"><parent link="{parent}"/><child link="l{i}"/>',
            f'    <origin xyz="{offset}"/><axis xyz="{axis}"/>',
            '    <limit lower="-3" upper="3" effort="10" velocity="10"/></joint>',
        ]
        parent, offset = f"l{i}", f"{l} 0 0"
    parts += ['  <link name="tip"/>', f'  <joint name="tipj" type="fixed"><parent link="{parent}"/>',
              f'    <child link="tip"/><origin xyz="{offset}"/></joint>', "</robot>"]
    return "\n".join(parts)
