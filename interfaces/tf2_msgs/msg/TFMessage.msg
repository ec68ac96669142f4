# tf2_msgs/msg/TFMessage as ROS 2 defines it: a set of transforms (on /tf and /tf_static).
geometry_msgs/TransformStamped[] transforms
