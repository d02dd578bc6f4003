"""Runs highway-env: scene extraction, datasets, closed-loop episodes, metrics, reports, CLI.

Subpackages by layer; a module imports only from its own layer or the layers below it
(tests/test_layers.py checks this):

  scene       highway-env wrapper, lanes, routes (plane geometry and boxes: the motion package)
  data        scene samples, interaction labels, dataset generation, manifest, stats
  rules       nuPlan's closed-loop rules (collisions and fault, TTC, drivable area, driving direction, comfort)
  loop        policies, one closed-loop episode, its log, the grid runner, the run directory
  evaluation  closed-loop metrics, aggregation, comparison, open-loop planning check, report, GIFs
  bench       benchmarks of dataset generation and of the closed loop
  cli         the `pioformer` command line (thin argparse shims)
"""
