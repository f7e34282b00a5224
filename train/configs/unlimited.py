"""The original 'unlimited' run (config/train_unlimited.yaml): FoundationStereo x1,
TartanAir x1, CREStereo x2, Falling Things x3, SceneFlow x5, started from the
SceneFlow run's weights."""

from train.configs.base import TrainConfig

CONFIG = TrainConfig(
    name="unlimited",
    preset="vitl",
    init="runs/sceneflow/final.safetensors",
    data="unlimited",
    roots={
        "foundation_stereo": "datasets/FoundationStereo",
        "tartanair": "datasets/TartanAir",
        "crestereo": "datasets/CREStereo",
        "falling_things": "datasets/FallingThings",
        "sceneflow": "datasets/SceneFlow",
    },
    val_sets=(("KITTI2015", "datasets/KITTI"), ("Middlebury", "datasets/Middlebury"), ("ETH3D", "datasets/ETH3D")),
)
