# Controller designed on the full-order design model (G); the plant is always the full model.
# Switching the controller is switching this file. Run here (from the repository, with the venv):
#   .venv/bin/reduction_node --ros-args --params-file config/full.yaml
#   .venv/bin/controller_node --ros-args --params-file config/full.yaml
# (with a colcon install and ROS 2 sourced: ros2 run lpv_reduction_ros reduction_node --ros-args --params-file ...)
# The reduction node designs through the same workflow and cache as lpv-demo and lpv-synthesise,
# from the same files: the same controller as theirs, computed once.
reduction_node:
  ros__parameters:
    model_file: ""            # plant source: empty = the benchmark below
    benchmark:
      n_masses: 10
      n_rho: 1
    design_model: full
    reduction_config: ""                # not used for the full model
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
