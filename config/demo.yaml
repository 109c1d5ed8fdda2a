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
  # weights, synthesis and evaluation options of lpv-synthesise (its plant/controllers sections are not
  # used: K, K_red, K_red_modal are designed on G and the two reductions above). The controller cache
  # key is the design model document + weights + synthesis options.
  synthesis:
    config: synthesis.yaml
  # lockstep loops over DDS with the full plant node; parameter files relative to this file
  # (controllers: K -> full.yaml, K_red -> reduced.yaml, K_red_modal -> modal.yaml by default)
  ros_loops: {n_steps: 2000, plant: plant.yaml, scheduling: scheduling.yaml, timeout: 120}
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
  synthesis:
    config: synthesis.yaml
    evaluation:
      stability_points: 21
      t_final: 20.0
      dt: 0.1
      omega: [1.0e-3, 1.0e+2, 80]
      profiles: {sine: {kind: sine, offset: 0.0, amplitude: 0.8, period: 10.0}}
  ros_loops: {n_steps: 500, plant: plant.yaml, scheduling: scheduling.yaml, timeout: 60}
