# The message of /tf and /tf_static: same package, name and field as ros2/geometry2's tf2_msgs.
geometry_msgs/TransformStamped[] transforms
