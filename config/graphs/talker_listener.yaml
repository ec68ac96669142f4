# The launcher's smoke-test graph: the listener exits after expected_count messages, which ends the graph.
nodes:
  - name: talker
    package: groot_common
    executable: talker
    params_files: [../talker_listener.yaml]
  - name: listener
    package: groot_common
    executable: listener
    params_files: [../talker_listener.yaml]
    required: true
