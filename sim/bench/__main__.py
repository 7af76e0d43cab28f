"""`python -m sim.bench`: the scenario-suite benchmark's command line (suite.main)."""
import sys

from sim.bench.suite import main

sys.exit(main())
