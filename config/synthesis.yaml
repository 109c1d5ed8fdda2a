# The paper's closed-loop case (Section IV-B): K, K_red, K_red_modal designed on G, G_red and
# G_red_modal, each evaluated in closed loop with the full G.
#   lpv-synthesise config/synthesis.yaml --out results/synthesis
plant: {n_masses: 10, n_rho: 1, coupling: paper}
weights:
  # W_S = (s/2 + 0.3) / (s + 3e-4): peak |S| <= 2*gamma at high frequency, crossover ~0.3 rad/s,
  # DC gain 1000 (integral-like action: |S(0)| <= gamma/1000). An exact integrator (pole at 0)
  # is not stabilisable in the generalized plant; see docs/synthesis.md.
  W_S: {num: [0.5, 0.3], den: [1.0, 3.0e-4]}
  # constant control weight: limits |KS| and makes the problem regular (D12 full column rank)
  W_KS: {gain: 0.1}
synthesis: {solver: clarabel, backoff: 1.05}
controllers:
  K: {design_model: full}
  # stand-in until lpv-reduce results are given: LPV balanced truncation to order 4;
  # replace by {file: ../results/reduction/unstructured/reduced_model.json} (a model document)
  K_red: {design_model: {balanced_truncation: {order: 4}}}
  # the modal model has no stand-in: it must come from lpv-reduce (config/reduction_modal.yaml)
  K_red_modal: {design_model: {file: ../results/reduction_modal/reduced_model.json}}
evaluation:
  stability_points: 101
  t_final: 40.0
  dt: 0.05
  sample_time: 0.02
