"""Benchmarks of dataset generation and of the closed loop (`pioformer bench generate|loop`)."""
