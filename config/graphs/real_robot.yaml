# The policy on a real Franka + RealSense (docs/deployment.md): camera -> rgbd -> vos -> pointcloud -> policy ->
# arm adapter -> MoveIt Servo (or a deoxys loop with arm_adapter.output=osc_delta). Policy and adapter start
# disabled: enable both by hand once the arm is clear. Fill in the calibration, annotation, objects, checkpoint:
#   groot_launch config/graphs/real_robot.yaml -p rgbd_node.calibration_file=calibration/camera.yaml \
#     -p vos_node.annotation=annotations/stack -p pointcloud_node.object_ids=[1,2] \
#     -p policy_node.checkpoint=runs/stack/epoch_100.pt
# The end-effector pose (/robot/ee_pose, PoseStamped in panda_link0) and /joint_states come from the arm's driver.
nodes:
  - name: realsense_node
    package: groot_perception
    executable: realsense_node
    required: true
    parameters: {width: 640, height: 480, fps: 30}
  - name: rgbd_node
    package: groot_perception
    executable: rgbd_node
    required: true
    parameters: {max_age: 0.2}
  - name: vos_node
    package: groot_perception
    executable: vos_node
    required: true
    parameters: {backend: "tabletop"}
  - name: pointcloud_node
    package: groot_perception
    executable: pointcloud_node
    required: true
  - name: policy_node
    package: groot_policy
    executable: policy_node
    required: true
    params_files: [../policy_node.yaml]
    parameters: {clock_mode: "realtime", enabled: false, max_linear_speed: 0.25, max_angular_speed: 1.0}
  - name: arm_adapter
    package: groot_bridge
    executable: arm_adapter_node
    required: true
    parameters: {limits_file: "config/arm_adapter.yaml", output: "servo", enabled: false}
