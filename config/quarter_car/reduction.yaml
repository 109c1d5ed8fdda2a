# Second example model: order-2 reduced model of the quarter car (4 states, two scheduling
# parameters k_s and c_s, two inputs, two outputs; lpv_reduction_ros/core/quarter_car.py):
#   .venv/bin/lpv-reduce config/quarter_car/reduction.yaml --out results/quarter_car_reduction
model:
  file: quarter_car.json
reduction:
  order: 2
  structure: affine
  method: barrier
  tol: 1.0e-4
  maxit: 40
