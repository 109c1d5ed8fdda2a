# The paper's modal case: order-4 reduced model whose state matrix A(delta) is 2x2 block
# diagonal for every delta (A0 and Bw block diagonal, Cv = I, Dvw = 0). Run here:
#   .venv/bin/lpv-reduce config/reduction_modal.yaml --out results/reduction_modal
# Every key of `reduction:` but `order` is a field of ReductionSettings (core/reduction/config.py).
model:
  benchmark: {n_masses: 10, n_rho: 1, coupling: paper}
reduction:
  order: 4
  structure: modal
  method: barrier
  tol: 1.0e-4
  maxit: 60
  frozen_points: 41
