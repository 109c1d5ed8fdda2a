# Plant node: the full benchmark plant (paper Section IV) integrated exactly at sample time Ts.
# Run here (from the repository): .venv/bin/plant_node --ros-args --params-file config/plant.yaml
# (with a colcon install and ROS 2 sourced: ros2 run lpv_reduction_ros plant_node --ros-args --params-file ...)
plant_node:
  ros__parameters:
    model_file: ""            # empty: the built-in benchmark below
    benchmark:
      n_masses: 10
      n_rho: 1
      mass: 1.0
      damping: 0.75
      k0: 0.5
      k_rho: 0.3
      rho_lo: -1.0
      rho_hi: 1.0
      coupling: paper
    sample_time: 0.01         # Ts [s]; the same value on every node
    mode: lockstep            # lockstep | free_running
    rate: 0.0                 # free running: wall-clock rate [Hz]; 0 = 1/sample_time
    n_steps: 0                # 0: run until stopped
    publish_clock: true
    clock_every_sample: false # lockstep: /clock at every sample (sim-time users); false: once per scheduling batch
    retransmit_period: 0.5    # lockstep: re-send a pending request after this long [s]
    stats_file: ""            # write the run summary (JSON) here at exit
    wait_for_subscribers: 0   # start sample 0 once /lpv/measurement has this many subscribers
