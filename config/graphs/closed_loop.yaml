# The closed loop on the simulated stand-in (lockstep): bridge -> rgbd -> vos -> pointcloud -> policy.
# groot_eval and `make demo` fill in the task, checkpoint, annotation, setting and episodes, e.g.
#   groot_launch config/graphs/closed_loop.yaml -p policy_node.checkpoint=checkpoints/stack/policy.pt \
#     -p vos_node.annotation=checkpoints/stack/annotation -p sim_bridge.episodes=5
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
    parameters: {clock_mode: "lockstep", enabled: true}
  - name: sim_bridge
    package: groot_bridge
    executable: sim_bridge_node
    params_files: [../sim_bridge.yaml]
    parameters:
      episodes: 1
      auto_reset: true
      wait_for_topics: ["/camera/color/image_raw", "/joint_states", "/robot/ee_pose", "/groot/episode"]
    required: true
