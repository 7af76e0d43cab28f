"""`python -m sim.kinematic`: the kinematic simulator's command line (simulator.main)."""
import sys

from sim.kinematic.simulator import main

sys.exit(main())
