# The workspace in the robot base frame (metres): the point-cloud crop and the policy's fixed normalization
# (docs/perception.md). One home, read by pointcloud_node, the dataset tools and the policy.
# Sim stand-in: table top at z = -0.112; lift/stack objects at x 0.4-0.75; pick_place_can bins at y -0.4..0.65.
workspace:
  min: [0.2, -0.5, -0.13]
  max: [1.0, 0.7, 0.45]
