# rosdistro names dadt_ros's package.xml relies on: key NAMES only, no definitions. Checked
# against package.xml by test/test_package_xml.py. Read from ros/rosdistro at commit
# 8468e88ccd523427f9131e39d2af0938f1c298b2 (2026-08-22). Add a name here only after finding it
# in that repository's file named below.
rosdistro_commit: 8468e88ccd523427f9131e39d2af0938f1c298b2
# rosdep/python.yaml: system and "-pip" Python keys
rosdep_python:
  - python3-hypothesis
  - python3-matplotlib
  - python3-numpy
  - python3-onnxruntime-pip
  - python3-pytest
  - python3-rosbags-pip
  - python3-scipy
  - python3-shapely
  - python3-sklearn
  - python3-tqdm
  - python3-yaml
# rosdep/python.yaml: defined only as end-of-life migration aliases; not to be used
eol_aliases:
  - python3-pytorch-pip
# Names rosdistro does not define (looked up, absent from rosdep/base.yaml and python.yaml)
undefined:
  - python3-apsw
  - python3-spconv-pip
  - python3-umap-learn-pip
  - python3-onnx-pip
# jazzy/distribution.yaml: released ROS 2 Jazzy packages (rosdep resolves them as ros-jazzy-*)
jazzy_packages:
  - action_msgs
  - ament_cmake
  - ament_index_python
  - builtin_interfaces
  - diagnostic_msgs
  - geometry_msgs
  - launch
  - launch_ros
  - lifecycle_msgs
  - rcl_interfaces
  - rclpy
  - rosgraph_msgs
  - rosidl_default_generators
  - rosidl_default_runtime
  - rviz2
  - sensor_msgs
  - std_msgs
  - std_srvs
  - tf2_msgs
  - tf2_ros_py
  - vision_msgs
  - visualization_msgs
