# Scheduling source of the quarter car: one profile per parameter (rho_profiles.<parameter>.*;
# a parameter without one takes rho.*) and the setpoint of the measured deflection (0: regulation).
# Run here (from the repository root): .venv/bin/scheduling_node --ros-args --params-file config/quarter_car/scheduling.yaml
scheduling_node:
  ros__parameters:
    model_file: config/quarter_car/quarter_car.json
    control_inputs: [force_kN]
    measured_outputs: [deflection_cm]
    sample_time: 0.0005
    mode: lockstep
    rate: 0.0
    lookahead: 1
    rho: {kind: constant, value: 16000.0}
    rho_profiles:
      k_s: {kind: sine, offset: 16000.0, amplitude: 3500.0, period: 0.8, phase: 0.0}   # [N/m], range 12000..20000
      c_s: {kind: steps, initial: 700.0, times: [0.15, 0.9], levels: [1300.0, 900.0]}  # [Ns/m], range 600..1400
    reference: {kind: constant, value: 0.0}
