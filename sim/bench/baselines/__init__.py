"""Benchmark baselines (BENCHMARKS.md), each a controller with `dscvf_step`'s signature returning its Commands.

- gvf_only: the cooperative GVF with no avoidance (best case for errors, worst for safety)
- composite_gvf: Yao et al. TAC 2022 composite GVF, fixed reactive / repulsive boundaries, smooth bumps
- cbf_filter: turning-circle control-barrier filter on the cooperative GVF command
- orca: constant-speed ORCA (pyrvo half-planes, course on the speed circle within one step's reach)
DSCVF's own variants (γ ≡ 1, γ ≡ 2, literal eq. 13, unlatched γ) are FieldOptions of `dscvf_step` (sim.bench).
"""
