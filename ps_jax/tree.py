"""Nested parameter dicts <-> flat {path tuple: leaf} maps.

The same contract as `flax.traverse_util.flatten_dict` / `unflatten_dict` (dicts are
nodes, everything else a leaf, empty dicts dropped), kept here because loading a
checkpoint and running a cached program must not import Flax: `import flax` pulls in
`flax.linen` and its dependencies, about 0.3 s of a second process's start.
"""
from __future__ import annotations

from typing import Any, Dict, Mapping, Tuple

Path = Tuple[str, ...]


def flatten(tree: Mapping, prefix: Path = ()) -> Dict[Path, Any]:
    """{"a": {"b": x}} -> {("a", "b"): x}, in the tree's key order."""
    out: Dict[Path, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, prefix + (k,)))
        else:
            out[prefix + (k,)] = v
    return out


def unflatten(flat: Mapping[Path, Any]) -> Dict[str, Any]:
    """{("a", "b"): x} -> {"a": {"b": x}}; a path that is also another path's
    prefix (a leaf with children) is a ValueError naming it."""
    out: Dict[str, Any] = {}
    for path, v in flat.items():
        node = out
        for i, k in enumerate(path[:-1]):
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ValueError(f"{'/'.join(path[:i + 1])} is a leaf and a node at once")
        if path[-1] in node:
            raise ValueError(f"{'/'.join(path)} is given twice or is a leaf and a node at once")
        node[path[-1]] = v
    return out
