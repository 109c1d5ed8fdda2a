# lpv-demo: the built-in default of the one-command reproduction of the paper (scripts/run-demo).
# Run here (from the repository): scripts/run-demo, or .venv/bin/lpv-demo --overwrite [--quick]
#
# designs: the reduction node's parameter files (relative to this file, or bundled config names).
#   Their reduction_node section names the reduction config (lpv-reduce's) and the synthesis config
#   (lpv-synthesise's weights and options) of each design, so the demo, lpv-synthesise and the
#   reduction node read the same files and share one cache; the demo's ROS stage runs the reduction
#   node on these files and checks that it publishes the controller designed here.
# default: the paper's experiment.
# quick:   a smaller variant for CI and tests (`lpv-demo --quick`): N = 4 masses, order-2 models,
#          few optimiser iterations, coarse grids (config/quick/). Its numbers are NOT the paper's.
default:
  benchmark: {n_masses: 10, n_rho: 1, coupling: paper}
  frozen_points: 41          # rho grid points for the frozen lower bound of G
  designs: {full: full.yaml, reduced: reduced.yaml, modal: modal.yaml}
  figures: {omega: [1.0e-2, 1.0e+1, 300], step_time: 60.0, step_points: 601}
  # the fields of EvaluationSettings (core/control_design/evaluation.py), as in config/synthesis.yaml
  evaluation: {stability_points: 101, t_final: 40.0, dt: 0.05, sample_time: 0.02}
  # lockstep loops over DDS with the full plant node; parameter files relative to this file
  ros_loops: {n_steps: 2000, plant: plant.yaml, scheduling: scheduling.yaml, timeout: 120}
quick:
  benchmark: {n_masses: 4, n_rho: 1, coupling: paper}
  frozen_points: 11
  designs: {full: quick/full.yaml, reduced: quick/reduced.yaml, modal: quick/modal.yaml}
  figures: {omega: [1.0e-2, 1.0e+1, 120], step_time: 40.0, step_points: 201}
  evaluation:
    stability_points: 21
    t_final: 20.0
    dt: 0.1
    sample_time: 0.02
    omega: [1.0e-3, 1.0e+2, 80]
    profiles: {sine: {kind: sine, offset: 0.0, amplitude: 0.8, period: 10.0}}
  ros_loops: {n_steps: 500, plant: plant.yaml, scheduling: scheduling.yaml, timeout: 60}
