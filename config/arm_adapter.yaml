# arm_adapter_node limits (docs/architecture.md): the end effector's box in the robot base frame and per-axis speeds.
# These suit the stand-in's table (top at z = -0.112 in panda_link0); measure your own cell before enabling a
# real arm, and keep the box clear of the table, fixtures and the camera.
workspace:
  min: [0.25, -0.40, -0.10]
  max: [0.85, 0.40, 0.50]
max_linear_speed: 0.25    # m/s per axis (the stand-in's OSC limit is 1 m/s; deoxys' default scale 0.05 m/step)
max_angular_speed: 1.0    # rad/s per axis
