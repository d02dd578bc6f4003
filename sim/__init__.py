"""Runs highway-env: scene extraction, datasets, closed-loop episodes, metrics, reports, CLI.

Subpackages by layer; a module imports only from its own layer or the layers below it
(tests/sim/test_layers.py checks this):

  scene       highway-env wrapper, lanes, routes, vehicle boxes, plane geometry
  data        scene samples, interaction labels, dataset generation, manifest, stats
  loop        policies, one closed-loop episode, its log, the grid runner, the run directory
  evaluation  closed-loop metrics, aggregation, comparison, open-loop planning check, report, GIFs
  bench       benchmarks of dataset generation and of the closed loop
  cli         the `pioformer` command line (thin argparse shims)
"""
