<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dadt_ros</name>
  <version>0.1.0</version>
  <description>
    Online few-shot domain adaptation of LiDAR 3D object detectors (DADT, Domain Adaptive
    Distill-Tuning): inference and adaptation nodes, simulator, readers, evaluation.
  </description>
  <maintainer email="dadt-ros@example.com">dadt_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages the Python code imports (test/test_package_xml.py keeps this list whole). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <!-- The tf2_ros Python module comes from tf2_ros_py (tf2_ros is the C++ library). -->
  <exec_depend>tf2_ros_py</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>vision_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>dadt_interfaces</exec_depend>
  <!-- launch/dadt.launch.py; RViz only with rviz:=true. -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>rviz2</exec_depend>

  <!-- System Python packages: rosdep keys that rosdistro defines (rosdep/python.yaml; the names
       are kept in test/rosdistro_keys.yaml and checked by test/test_package_xml.py). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <!-- From PyPI through rosdep's "-pip" keys (rosbags brings apsw, which it requires). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-onnxruntime-pip</exec_depend>
  <!-- Not rosdep keys: install with `pip install -r requirements.txt` (pinned there).
       pip-requirements: torch spconv onnx
       rosdistro defines no key for spconv or onnx; its python3-torch is Ubuntu's
       torch, not the version spconv's wheels are built against, and python3-pytorch-pip is an
       end-of-life alias that installs an unpinned torch. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
