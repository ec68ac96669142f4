# The stand-in driven by the scripted expert (lockstep): the bridge ends the graph after `episodes`.
nodes:
  - name: sim_bridge
    package: groot_bridge
    executable: sim_bridge_node
    params_files: [../sim_bridge.yaml]
    parameters: {episodes: 2, auto_reset: true}
    required: true
  - name: expert_teleop
    package: groot_bridge
    executable: expert_teleop_node
    parameters: {task: "stack"}
