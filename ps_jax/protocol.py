"""The evaluation protocol of each benchmark: which loader, mask and Bad threshold.

:data:`EVAL_CONFIGS` lists the settings of the original evaluation (dataset,
mask, Bad threshold); :func:`eval_config` looks one up by name and
:func:`build` makes its dataset (``datasets.py``) under a root folder.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Callable

from . import datasets as D

__all__ = ["EvalConfig", "EVAL_CONFIGS", "eval_config", "build"]




@dataclass(frozen=True)
class EvalConfig:
    """One evaluation setting of the original protocol.

    ``mask`` is None for datasets whose validity has no all/noc switch.
    ``root`` describes the folder :func:`build` expects.
    """

    name: str
    loader: Callable[..., D.StereoDataset]
    kwargs: dict
    threshold: float
    mask: str | None
    root: str


EVAL_CONFIGS: dict[str, EvalConfig] = {
    c.name: c
    for c in [
        EvalConfig("KITTI2012", D.kitti, {"year": "2012"}, 3.0, "all", "KITTI root holding 2012/"),
        EvalConfig("KITTI2015", D.kitti, {"year": "2015"}, 3.0, "all", "KITTI root holding 2015/"),
        EvalConfig(
            "Middlebury", D.middlebury, {"year": "MiddEval3", "resolution": "H"}, 2.0, "noc",
            "Middlebury root holding MiddEval3/",
        ),
        *[
            EvalConfig(
                f"Middlebury{r}", D.middlebury, {"year": "MiddEval3", "resolution": r}, 2.0, "noc",
                f"Middlebury root holding MiddEval3/ (training{r}/)",
            )
            for r in D.MIDDEVAL3_RESOLUTIONS
        ],
        EvalConfig("Middlebury2021", D.middlebury, {"year": "2021"}, 2.0, "noc", "Middlebury root holding 2021/"),
        EvalConfig("ETH3D", D.eth3d, {}, 1.0, "noc", "ETH3D root holding two_view_training/"),
        *[
            EvalConfig(
                f"DrivingStereo{w.capitalize()}", D.driving_stereo, {"weather": w, "resolution": "H"}, 3.0, None,
                f"DrivingStereo root holding {w}/",
            )
            for w in D.DRIVINGSTEREO_WEATHERS
        ],
        EvalConfig("BoosterQ", D.booster, {"split": "train", "light": "balanced"}, 2.0, None,
                   "quarter-resolution Booster root holding train/"),
    ]
}


def eval_config(name: str) -> EvalConfig:
    """Look up an evaluation config by name (case-insensitive)."""
    by_lower = {k.lower(): v for k, v in EVAL_CONFIGS.items()}
    try:
        return by_lower[name.lower()]
    except KeyError:
        raise ValueError(f"unknown dataset {name!r}; choose from {', '.join(EVAL_CONFIGS)}") from None


def build(name: str, root: str | os.PathLike, mask: str | None = None, split: str | None = None) -> D.StereoDataset:
    """Make the dataset of evaluation config ``name`` under ``root``.

    Parameters
    ----------
    mask : {"all", "noc"}, optional
        Overrides the config's mask where the dataset has the switch
        (KITTI, Middlebury, ETH3D); ignored otherwise.
    split : str, optional
        Overrides the split (e.g. ``"testing"`` for KITTI, ``"test"`` for
        MiddEval3/ETH3D), giving samples without GT.
    """
    cfg = eval_config(name)
    kwargs = dict(cfg.kwargs)
    if cfg.mask is not None:
        kwargs["mask"] = mask or cfg.mask
    if split is not None:
        if cfg.loader is D.driving_stereo:
            raise ValueError(f"{cfg.name} has no split option")
        kwargs["split"] = split
    ds = cfg.loader(root, **kwargs)
    ds.name = cfg.name
    return ds
