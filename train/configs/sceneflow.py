"""The original SceneFlow run (config/train_sceneflow.yaml): finalpass Things +
Monkaa + Driving, from Depth Anything V2 ViT-L, 200k steps of batch 8."""

from train.configs.base import TrainConfig

CONFIG = TrainConfig(
    name="sceneflow",
    preset="vitl",
    init="checkpoints/depth_anything_v2_vitl.pth",
    data="sceneflow",
    roots={"sceneflow": "datasets/SceneFlow"},
    val_sets=(("KITTI2015", "datasets/KITTI"), ("Middlebury", "datasets/Middlebury"), ("ETH3D", "datasets/ETH3D")),
)
