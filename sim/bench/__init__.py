"""Benchmarks and the paper's reproduction, on the kinematic simulator and on the SITL rig.

    python -m sim.bench ...              the scenario suite S0-S7 against the baselines (suite.py)
    python -m sim.bench.field ...        cost of dscvf_step against fleet size
    python -m sim.bench.sitl ...         the rig's real-time factor
    python -m sim.bench.gcs ...          the GCS loop latency, from its own tlog
    python -m sim.bench.loiterers ...    passing aircraft that do not avoid, on the rig's tracks
    python -m sim.bench.gcs_model ...    the kinematic GCS model's lags fitted on the rig, its predictions vs flights
    python -m sim.bench.reproduce ...    the paper's Fig. 4 and Fig. 5

Nothing is imported here: each benchmark imports only what it uses (the suite's ORCA baseline needs pyrvo).
"""
