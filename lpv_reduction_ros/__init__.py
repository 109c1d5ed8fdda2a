"""lpv_reduction_ros: fixed-structure model reduction and gain-scheduled control of LPV systems.

The numerical library lives in :mod:`lpv_reduction_ros.core` (no ROS imports); the ROS 2 nodes in
:mod:`lpv_reduction_ros.nodes`; command-line tools in :mod:`lpv_reduction_ros.tools`.
"""

__version__ = "0.1.0"
