# The realtime graph fed by a recorded episode played as a live 20 Hz camera (bag_player live: frames at their
# recorded stamps' spacing, restamped with the wall time they go out): bag_player -> rgbd -> vos -> pointcloud ->
# policy. Nothing acts on the commands; this is how bench/latency_bench.py --bag measures the graph without the
# simulator's rendering on the same CPU. Set the bag, checkpoint and annotation, e.g.
#   groot_launch config/graphs/closed_loop_live.yaml -p player.bag=work/reproduce/stack/bags/stack-canonical-seed0 \
#     -p policy_node.checkpoint=checkpoints/stack/policy.pt -p vos_node.annotation=checkpoints/stack/annotation
nodes:
  - name: rgbd_node
    package: groot_perception
    executable: rgbd_node
    required: true
  - name: vos_node
    package: groot_perception
    executable: vos_node
    required: true
    parameters: {backend: "tabletop"}
  - name: pointcloud_node
    package: groot_perception
    executable: pointcloud_node
    required: true
    parameters: {object_ids: [1, 2]}
  - name: policy_node
    package: groot_policy
    executable: policy_node
    required: true
    params_files: [../policy_node.yaml]
    parameters: {clock_mode: "realtime", enabled: true}
  - name: player
    package: groot_bridge
    executable: bag_player
    required: true
    parameters:
      live: true
      loop: true
      preload: true
      # the camera, the robot state and the calibration; not the recorded commands or simulator truth
      topics: ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info",
               "/camera/extrinsics", "/joint_states", "/robot/ee_pose", "/groot/episode"]
      wait_for_topics: ["/camera/color/image_raw", "/groot/rgbd/color", "/groot/masks", "/groot/object_points"]
