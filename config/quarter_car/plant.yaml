# Plant node for the second example, the quarter car (core/quarter_car.py; 4 states, k_s and c_s
# scheduled). Run here (from the repository root, where model_file is found):
#   .venv/bin/plant_node --ros-args --params-file config/quarter_car/plant.yaml
# The loop measures the suspension deflection and drives the actuator force; the road input is held
# at zero and the run starts from a 5 cm road step: a step z_r = h at t = 0 makes the tyre
# deflection z_u - z_r = -h at once (state 3), the other states start at zero.
plant_node:
  ros__parameters:
    model_file: config/quarter_car/quarter_car.json
    control_inputs: [force_kN]          # /lpv/control; the road velocity input is zero
    measured_outputs: [deflection_cm]   # /lpv/measurement
    initial_state: [0.0, 0.0, -0.05, 0.0]
    sample_time: 0.0005       # Ts [s]: the controller has poles near 1200 rad/s (and an unstable pair); the same on every node
    mode: lockstep
    rate: 0.0
    n_steps: 0
    publish_clock: true
    retransmit_period: 0.5
    stats_file: ""
    wait_for_subscribers: 0
