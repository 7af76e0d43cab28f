"""Simulation side of dscvf-gcs, in three packages:

- sim.rig: the JSBSim SITL fleet (`dscvf-sitl`)
- sim.kinematic: the kinematic fleet simulator (`python -m sim.kinematic`)
- sim.bench: benchmarks and the paper's reproduction (`python -m sim.bench`, `python -m sim.bench.field`, ...)

sim.rig and sim.kinematic do not import each other; sim.bench uses both.
"""
