# Controller node (and the reduction node that publishes its document) of the quarter car. The
# controller is designed on the generalized plant (config/quarter_car/synthesis.yaml, lpv-synthesise
# or lpv-demo --config config/quarter_car/demo.yaml): it reads the measured deflection y and outputs
# the force, u = K y (controller_input: measurement; e = y - r with the setpoint r = 0).
# Run here (from the repository root):
#   .venv/bin/reduction_node --ros-args --params-file config/quarter_car/controller.yaml
#   .venv/bin/controller_node --ros-args --params-file config/quarter_car/controller.yaml
reduction_node:
  ros__parameters:
    model_file: config/quarter_car/quarter_car.json
    design_model: full
    controller_file: config/quarter_car/K.json   # the shipped design (lpv-demo --config config/quarter_car/demo.yaml)
    use_cache: true
controller_node:
  ros__parameters:
    model_file: config/quarter_car/quarter_car.json
    control_inputs: [force_kN]
    measured_outputs: [deflection_cm]
    controller_input: measurement
    allow_unstable: true      # K has an unstable pair of poles (121 +- 133j rad/s); the closed loop is stable (the watchdog still guards it)
    parameter_names: ["k_s", "c_s"]
    sample_time: 0.0005
    mode: lockstep
    saturate: false
    u_min: -10.0
    u_max: 10.0
    output_limit: 1.0e6
