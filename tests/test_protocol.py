"""The evaluation protocol registry: each benchmark's loader, mask and threshold."""

import numpy as np
import pytest

from ps_jax import protocol as P
from test_datasets import _mb_scene, _write_gt


def test_registry_defaults():
    expect = {
        "KITTI2012": ("all", 3.0), "KITTI2015": ("all", 3.0),
        "Middlebury": ("noc", 2.0), "MiddleburyF": ("noc", 2.0), "MiddleburyH": ("noc", 2.0),
        "MiddleburyQ": ("noc", 2.0), "Middlebury2021": ("noc", 2.0), "ETH3D": ("noc", 1.0),
        "DrivingStereoCloudy": (None, 3.0), "DrivingStereoFoggy": (None, 3.0),
        "DrivingStereoRainy": (None, 3.0), "DrivingStereoSunny": (None, 3.0),
        "BoosterQ": (None, 2.0),
    }
    assert {k: (c.mask, c.threshold) for k, c in P.EVAL_CONFIGS.items()} == expect
    assert P.eval_config("kitti2015").name == "KITTI2015"
    assert P.EVAL_CONFIGS["Middlebury"].kwargs == {"year": "MiddEval3", "resolution": "H"}
    for r in "FHQ":
        assert P.EVAL_CONFIGS[f"Middlebury{r}"].kwargs == {"year": "MiddEval3", "resolution": r}
    assert all(c.kwargs.get("resolution") == "H" for k, c in P.EVAL_CONFIGS.items() if k.startswith("Driving"))
    with pytest.raises(ValueError, match="unknown dataset"):
        P.eval_config("Sintel")


def test_build_mask_override(tmp_path):
    folder = tmp_path / "MiddEval3" / "trainingH" / "Jadeplant"
    left, gt, m = _mb_scene(folder, 3)
    _write_gt(folder, "disp0GT.pfm", gt, m)
    noc = P.build("Middlebury", tmp_path)[0].valid
    all_ = P.build("Middlebury", tmp_path, mask="all")[0].valid
    assert noc.sum() == ((m == 255) & np.isfinite(gt)).sum()
    assert all_.sum() == ((m > 0) & np.isfinite(gt)).sum()
    assert all_.sum() > noc.sum()
