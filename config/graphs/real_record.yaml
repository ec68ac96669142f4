# Recording teleoperated demonstrations on a real Franka + RealSense (docs/deployment.md). Your teleop node
# publishes /groot/cmd/twist + /groot/cmd/gripper; the adapter forwards them to the arm within the limits, the
# recorder keeps one bag per demo, marked with `groot_episode start` / `groot_episode end --success`:
# rgbd_node publishes the calibration (latched /groot/camera_extrinsics), so every bag carries its T_base_camera:
#   groot_launch config/graphs/real_record.yaml -p rgbd_node.calibration_file=calibration/camera.yaml \
#     -p recorder.output_dir=bags/real/stack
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
  - name: recorder
    package: groot_bridge
    executable: recorder_node
    required: true
    stop_last: true   # it takes the last messages of the others before it closes its bag
    parameters: {output_dir: "bags/real"}
  - name: arm_adapter
    package: groot_bridge
    executable: arm_adapter_node
    required: true
    parameters: {limits_file: "config/arm_adapter.yaml", output: "servo", enabled: false}
