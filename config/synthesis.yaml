# The paper's closed-loop case (Section IV-B): K, K_red, K_red_modal designed on G, G_red and
# G_red_modal, each evaluated in closed loop with the full G. Run here (from the repository):
#   .venv/bin/lpv-synthesise config/synthesis.yaml --out results/synthesis
# The reductions and controllers come from the one cache shared with lpv-reduce, lpv-demo and the
# reduction node (--no-cache to compute everything again; about 2 minutes on an idle 2-core machine).
# The weights and synthesis options below are also what the reduction node reads (synthesis_config).
plant: {benchmark: {n_masses: 10, n_rho: 1, coupling: paper}}
weights:
  # W_S = (s/2 + 0.3) / (s + 3e-4): peak |S| <= 2*gamma at high frequency, crossover ~0.3 rad/s,
  # DC gain 1000 (integral-like action: |S(0)| <= gamma/1000). An exact integrator (pole at 0)
  # is not stabilisable in the generalized plant; see docs/synthesis.md.
  W_S: {num: [0.5, 0.3], den: [1.0, 3.0e-4]}
  # constant control weight: limits |KS| and makes the problem regular (D12 full column rank)
  W_KS: {gain: 0.1}
# the fields of SynthesisOptions (core/control_design/lpv_synthesis.py); solvers: the SDP solver chain
synthesis: {backoff: 1.05}
controllers:
  K: {design_model: full}
  # design models from the reduction configs (lpv-reduce's; relative to this file)
  K_red: {design_model: {reduction: reduction_affine.yaml}}
  K_red_modal: {design_model: {reduction: reduction_modal.yaml}}
evaluation:
  stability_points: 101
  t_final: 40.0
  dt: 0.05
  sample_time: 0.02
