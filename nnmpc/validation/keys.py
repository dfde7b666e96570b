"""Reading a composed config for the checks: a dotted key's value, and what kind of node it is."""

from __future__ import annotations

from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf


def select(cfg: Any, key: str) -> tuple[bool, Any]:
    """(present, value) of the dotted ``key`` in a config, or in plain dicts (one robot's draw)."""
    if isinstance(cfg, dict):
        node: Any = cfg
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                return False, None
            node = node[part]
        return True, node
    sentinel = object()
    value = OmegaConf.select(cfg, key, default=sentinel, throw_on_missing=False)
    return value is not sentinel, value


def value(cfg: Any, key: str) -> Any:
    """The value of the dotted ``key`` (None where absent)."""
    return select(cfg, key)[1]


def is_seq(x: Any) -> bool:
    return isinstance(x, (ListConfig, list, tuple))


def is_map(x: Any) -> bool:
    return isinstance(x, (DictConfig, dict))
