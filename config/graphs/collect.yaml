# Demonstration collection: the stand-in, the scripted expert on the teleop topics, and the recorder
# (one bag per episode). `make collect TASK=stack N=50` fills in task, episodes and output folder.
nodes:
  - name: recorder
    package: groot_bridge
    executable: recorder_node
    parameters: {output_dir: "bags/collected"}
    required: true   # what is not recorded is lost: the graph stops without its recorder
    stop_last: true  # it takes the last messages of the others before it closes its bag
  - name: expert_teleop
    package: groot_bridge
    executable: expert_teleop_node
    parameters: {task: "stack"}
  - name: sim_bridge
    package: groot_bridge
    executable: sim_bridge_node
    params_files: [../sim_bridge.yaml]
    parameters:
      episodes: 2
      auto_reset: true
      wait_for_topics: ["/camera/color/image_raw", "/sim/object_poses", "/groot/episode"]
    required: true
