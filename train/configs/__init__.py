"""Training configurations, one Python file each (see base.TrainConfig)."""
