"""`python -m sim.cli ...` runs the `pioformer` command line."""
from sim.cli import main

raise SystemExit(main())
