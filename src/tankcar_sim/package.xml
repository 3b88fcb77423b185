<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tankcar_sim</name>
  <version>0.1.0</version>
  <description>22-DOF partially filled tank car on two Y25 bogies with LQR active suspension: model, simulation, plant/actuator/recorder nodes and the tankcar CLI.</description>
  <maintainer email="maintainers@tankcar.dev">tankcar maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tankcar_ros</exec_depend>
  <exec_depend>tankcar_track</exec_depend>
  <exec_depend>tankcar_lqr</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pip keys: rosbags from ros/rosdistro's rosdep/python.yaml; dask and distributed
       (tankcar montecarlo) from rosdep/tankcar.yaml of this repository (docs/interfaces.md) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-dask-pip</exec_depend>
  <exec_depend>python3-distributed-pip</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-psutil</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>builtin_interfaces</test_depend>
  <test_depend>ament_index_python</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
