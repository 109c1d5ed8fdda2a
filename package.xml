<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lpv_reduction_ros</name>
  <version>0.1.0</version>
  <description>
    Model reduction and controller synthesis for LPV systems in LFT form with certified
    L2-gain bounds, and a ROS 2 node suite (plant, scheduling, reduction, controller, recorder)
    that runs the closed loop.
  </description>
  <maintainer email="maintainers@users.noreply.lpvreductionros.example">lpv_reduction_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>rosgraph_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>diagnostic_msgs</depend>
  <depend>std_srvs</depend>
  <depend>python3-numpy</depend>
  <depend>python3-scipy</depend>
  <depend>python3-yaml</depend>
  <depend>python3-matplotlib</depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
