"""Checkpoint conversion between the original PyTorch layout and Flax (``python -m convert.torch_to_flax``)."""
