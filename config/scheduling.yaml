# Scheduling source: rho(t) for every plant parameter and the reference r(t).
# Run here (from the repository): .venv/bin/scheduling_node --ros-args --params-file config/scheduling.yaml
# (with a colcon install and ROS 2 sourced: ros2 run lpv_reduction_ros scheduling_node --ros-args --params-file ...)
# Profile kinds: constant (value), steps (initial, times, levels), sine (offset, amplitude,
# period, phase), ramps (times, levels = knot values), random (lo, hi, rate_limit,
# knot_interval, seed, initial). A profile outside the parameter range stops the node at start.
scheduling_node:
  ros__parameters:
    model_file: ""            # same plant source as plant.yaml (parameter names and ranges)
    benchmark:
      n_masses: 10
      n_rho: 1
      rho_lo: -1.0
      rho_hi: 1.0
    sample_time: 0.01
    mode: lockstep
    rate: 0.0
    lookahead: 8              # lockstep: samples ahead of the plant (rho_{k+1}.. before the plant needs them);
                              # at most 9: a burst of lookahead + 1 samples must fit the depth 10 of the loop QoS
    batch: 4                  # lockstep: sent in batches of this many (fewer wakeups per sample)
    rho:
      kind: sine
      offset: 0.0
      amplitude: 0.8
      period: 4.0
      phase: 0.0
    reference:
      kind: steps
      initial: 0.0
      times: [0.1]
      levels: [1.0]
