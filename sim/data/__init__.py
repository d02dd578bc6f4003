"""The data layer: scene samples from the simulator, interaction labels, dataset generation and stats."""
