"""Packaging beyond what pyproject.toml can say: the top-level ``conf/`` (the one source of the
Hydra configs) ships inside the wheel as the package data of ``nnmpc.conf``, so an installed
``nnmpc`` finds its configs at ``nnmpc/conf`` (see :func:`nnmpc.cli.conf_dir`)."""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["nnmpc*", "train*"]), "nnmpc.conf"],
    package_dir={"nnmpc.conf": "conf"},
)
