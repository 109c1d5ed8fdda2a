# lpv-demo: the built-in default of the one-command reproduction of the paper (scripts/run-demo).
#
# default: the paper's experiment. The reductions refer to the committed paper configs, so the
#          cache key (settings_sha256 of the reduction settings) is the same as `lpv-reduce` on them.
# quick:   a smaller variant for CI and tests (`lpv-demo --quick`): N = 4 masses, order-2 models,
#          few optimiser iterations, coarse grids. Its numbers are NOT the paper's.
default:
  benchmark: {n_masses: 10, n_rho: 1, coupling: paper}
  frozen_points: 41          # rho grid points for the frozen lower bound of G
  reductions:                # a path (relative to this file) or an inline {model:, reduction:} mapping
    unstructured: reduction_unstructured.yaml
    modal: reduction_modal.yaml
  figures: {omega: [1.0e-2, 1.0e+1, 300], step_time: 60.0, step_points: 601}
quick:
  benchmark: {n_masses: 4, n_rho: 1, coupling: paper}
  frozen_points: 11
  reductions:
    unstructured:
      model: {benchmark: {n_masses: 4, n_rho: 1, coupling: paper}}
      reduction: {order: 2, structure: affine, method: barrier, tol: 1.0e-3, maxit: 4, frozen_points: 11}
    modal:
      model: {benchmark: {n_masses: 4, n_rho: 1, coupling: paper}}
      reduction: {order: 2, structure: modal, method: barrier, tol: 1.0e-3, maxit: 4, frozen_points: 11}
  figures: {omega: [1.0e-2, 1.0e+1, 120], step_time: 40.0, step_points: 201}
