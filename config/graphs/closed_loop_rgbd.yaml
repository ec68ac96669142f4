# The closed loop of the end-to-end RGB-D baseline (lockstep): bridge -> rgbd -> policy (no VOS, no point clouds).
# groot_eval picks this graph for a checkpoint of the rgbd configuration.
nodes:
  - name: rgbd_node
    package: groot_perception
    executable: rgbd_node
    required: true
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
