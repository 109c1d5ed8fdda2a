"""ROS 2 nodes of lpv_reduction_ros (thin layers: parameters -> frozen config -> core).

Each module has ``main(args=None) -> int`` and runs as ``python -m lpv_reduction_ros.nodes.<name>``
or through its console entry point. Topics and the lockstep protocol: docs/topics.md.
"""
