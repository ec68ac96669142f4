# The closed loop (closed_loop.yaml) plus a recorder keeping what the policy saw, one bag per episode, for
# videos and overlays (groot_eval --media, make demo).
nodes:
  - name: recorder
    package: groot_bridge
    executable: recorder_node
    parameters:
      topics: ["/groot/episode", "/groot/rgbd/color", "/groot/masks", "/groot/object_points", "/groot/cmd/twist",
               "/groot/cmd/gripper", "/joint_states", "/robot/ee_pose"]
      output_dir: "bags/closed_loop"
    required: true   # what is not recorded is lost: the graph stops without its recorder
    stop_last: true  # it takes the last messages of the others before it closes its bag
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
