# Read by colcon (colcon-defaults) when it runs in this checkout: the interface packages sit
# inside the dadt_ros package root, where colcon's crawl stops, so they are named as base paths.
# In a workspace holding this repository (ws/src/dadt_ros), scripts/link_interfaces.sh links them
# into ws/src/, where a plain `colcon build` finds them (docs/ros_package.md says more).
build:
  base-paths: [".", "interfaces"]
list:
  base-paths: [".", "interfaces"]
test:
  base-paths: [".", "interfaces"]
info:
  base-paths: [".", "interfaces"]
graph:
  base-paths: [".", "interfaces"]
