# Reduction node of the quarter car designing its controller through the generalized-plant route:
# the same lpv-synthesise config (config/quarter_car/synthesis.yaml: generalized_plant {file, n_meas,
# n_ctrl} and synthesis), the same workflow and cache, so the controller published is lpv-synthesise's
# (and lpv-demo's, whose run fills the cache: then this is a cache hit; cold, the synthesis takes a few
# minutes). Run here (from the repository root):
#   .venv/bin/reduction_node --ros-args --params-file config/quarter_car/reduction_node.yaml
# (config/quarter_car/controller.yaml's reduction_node section publishes the shipped K.json instead).
reduction_node:
  ros__parameters:
    model_file: config/quarter_car/quarter_car.json
    design_model: full
    synthesis_config: config/quarter_car/synthesis.yaml
    use_cache: true
