"""The closed-loop layer: policies, one episode, its log, the grid runner and the run directory."""
