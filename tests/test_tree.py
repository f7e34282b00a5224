"""ps_jax.tree: the flat/nested parameter maps agree with flax.traverse_util's."""
import numpy as np
import pytest
from flax import traverse_util

from ps_jax import tree


def _sample():
    return {"fnet": {"vit": {"kernel": np.ones((3, 4)), "bias": np.zeros(4)}, "empty": {}},
            "head": {"w": 2.0}, "scalar": np.float32(1.5)}


def test_flatten_matches_flax_including_order_and_empty_nodes():
    t = _sample()
    ours, theirs = tree.flatten(t), traverse_util.flatten_dict(t)
    assert list(ours) == list(theirs)  # same paths, same order, {} dropped
    assert all(ours[k] is theirs[k] for k in ours)
    assert ("fnet", "empty") not in ours


def test_unflatten_inverts_flatten():
    t = _sample()
    back = tree.unflatten(tree.flatten(t))
    assert back == traverse_util.unflatten_dict(traverse_util.flatten_dict(t))
    assert back["fnet"]["vit"]["kernel"] is t["fnet"]["vit"]["kernel"]


@pytest.mark.parametrize("flat", [{("a",): 1, ("a", "b"): 2}, {("a", "b"): 2, ("a",): 1}])
def test_unflatten_names_a_path_that_is_leaf_and_node(flat):
    with pytest.raises(ValueError, match=r"\ba\b"):
        tree.unflatten(flat)
