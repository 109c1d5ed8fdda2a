# Ten parameters (one per spring) of the N = 10 benchmark, order 4: the issue-11 case. The rational
# structure `lft` (Dvw of the reduced model free), optimised on the Riccati route with D/G multipliers,
# then certified with full-block multipliers on the pairs of neighbouring parameters
# (docs/reduction.md "Ten parameters": 0.0881884 against the D/G bound 0.1120482, about 3 minutes on
# the 2-core machine, peak 1.7 GB). Run here:
#   .venv/bin/lpv-reduce config/reduction_ten_parameters.yaml --out results/reduction_ten_parameters
# Every key of `reduction:` but `order` is a field of ReductionSettings (core/reduction/config.py).
model:
  benchmark: {n_masses: 10, n_rho: 10, coupling: paper}
reduction:
  order: 4
  structure: lft
  method: riccati
  maxit: 60
  schedule: auto
  final_multipliers: full-block-pairs
