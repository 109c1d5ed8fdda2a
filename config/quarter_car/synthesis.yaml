# Second example model: an active-suspension controller for the quarter car as a user's own
# generalized plant (disturbances road velocity and measurement noise; performance body
# acceleration, suspension deflection, force; measurement deflection; control force):
#   .venv/bin/lpv-synthesise config/quarter_car/synthesis.yaml --out results/quarter_car_synthesis
generalized_plant: {file: quarter_car_generalized_plant.json, n_meas: 1, n_ctrl: 1}
synthesis: {backoff: 1.05}
evaluation: {grid_points: 3, t_final: 5.0, dt: 0.005}
