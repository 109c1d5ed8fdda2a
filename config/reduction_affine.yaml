# The paper's unstructured case: order-4 reduced model of the N = 10 benchmark (n_rho = 1),
# affine in the scheduling parameter (Dvw = 0, order + 1 = 5 delta channels). Run here:
#   .venv/bin/lpv-reduce config/reduction_affine.yaml --out results/reduction_affine
# Every key of `reduction:` but `order` is a field of ReductionSettings (core/reduction/config.py).
model:
  benchmark: {n_masses: 10, n_rho: 1, coupling: paper}
reduction:
  order: 4
  structure: affine
  method: barrier
  tol: 1.0e-4
  maxit: 40
  frozen_points: 41
