# lpv-demo of the second example, the quarter car (core/quarter_car.py): analysis, reduction,
# generalized-plant synthesis, the closed loop over ROS (composed loop_node and five processes,
# one bag each) compared with each other and with the offline sampled-data simulation.
# Run here (from the repository root):
#   .venv/bin/lpv-demo --config config/quarter_car/demo.yaml --out results/quarter_car --overwrite
# (the README's quarter-car section and docs/figures/quarter_car_*.png come from this run).
# quick: the same designs (one cache entry each) with coarser lower-bound searches and a shorter ROS
#        loop (lpv-demo --config config/quarter_car/demo.yaml --quick); the synthesis is the slow part
#        and is not shortened; its time-varying lower bounds are not informative (too short a search).
default:
  kind: generalized_plant
  model: {file: quarter_car.json}
  frozen_points: 9           # grid points per parameter for the frozen lower bounds
  tv_max_steps: 2048         # horizon limit of the time-varying lower-bound search of G (G - G_red: reduction.yaml tv_max_steps)
  reduction: reduction.yaml  # lpv-reduce's config
  synthesis: synthesis.yaml  # lpv-synthesise's config (generalized_plant route)
  ros_loop: {n_steps: 3000, plant: plant.yaml, scheduling: scheduling.yaml, controller: controller.yaml, timeout: 120}
quick:
  kind: generalized_plant
  model: {file: quarter_car.json}
  frozen_points: 3
  tv_max_steps: 256
  reduction: reduction.yaml
  synthesis: synthesis.yaml
  ros_loop: {n_steps: 600, plant: plant.yaml, scheduling: scheduling.yaml, controller: controller.yaml, timeout: 60}
