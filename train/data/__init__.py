"""Training data: dataset readers, augmentation, synthetic scenes and the batch loader."""
