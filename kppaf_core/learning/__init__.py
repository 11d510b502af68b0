"""Learning: training labels, the dataset, the network, the configs, checkpoints and the training loop."""
