"""Learning: training labels, the dataset, the network, checkpoints and training (configs: kppaf_core.config)."""
