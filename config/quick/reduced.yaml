# The --quick variant of config/reduced.yaml (lpv-demo --quick; N = 4, order 2): not the paper's numbers.
# Run here: .venv/bin/reduction_node --ros-args --params-file config/quick/reduced.yaml
reduction_node:
  ros__parameters:
    model_file: ""            # plant source: empty = the benchmark below
    benchmark:
      n_masses: 4
      n_rho: 1
    design_model: reduced
    reduction_config: quick/reduction_affine.yaml
    synthesis_config: synthesis.yaml    # its weights and synthesis options
    cache_dir: ""             # empty: the default cache ($LPV_REDUCTION_ROS_CACHE or ~/.cache/lpv_reduction_ros)
    use_cache: true
    controller_file: ""       # set to publish a precomputed controller document instead
    design_model_file: ""
    bounds_file: ""
controller_node:
  ros__parameters:
    sample_time: 0.01
    mode: lockstep
    parameter_names: ["rho_1"]
    saturate: false
    u_min: -10.0
    u_max: 10.0
