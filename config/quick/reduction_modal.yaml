# The --quick variant of config/reduction_modal.yaml (N = 4, order 2, few iterations; not the paper's).
model: {benchmark: {n_masses: 4, n_rho: 1, coupling: paper}}
reduction: {order: 2, structure: modal, method: barrier, tol: 1.0e-3, maxit: 4, frozen_points: 11}
