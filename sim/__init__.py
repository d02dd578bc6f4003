"""Runs highway-env: scene extraction, datasets, closed-loop episodes, metrics, reports, CLI."""
