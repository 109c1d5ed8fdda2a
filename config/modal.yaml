# Controller designed on the order-4 modal reduced model (G_red_modal); the plant is always the full model.
# Switching the controller is switching this file:
#   ros2 run lpv_reduction_ros reduction_node --ros-args --params-file config/modal.yaml
#   ros2 run lpv_reduction_ros controller_node --ros-args --params-file config/modal.yaml
reduction_node:
  ros__parameters:
    model_file: ""            # plant source: empty = the benchmark below
    benchmark:
      n_masses: 10
      n_rho: 1
    design_model: modal
    order: 4                  # reduced order (ignored for design_model full)
    structure: modal
    weights_file: ""          # empty: the built-in paper weights of the synthesis code
    cache_dir: ""             # empty: no cache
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
