# sim_bridge_node defaults (docs/simulation.md). Perturbation fields left out take the named setting's magnitudes.
sim_bridge:
  ros__parameters:
    task: "stack"
    seed: 0
    camera: "agentview"
    width: 224
    height: 224
    clock_mode: "lockstep"
    watchdog_timeout: 0.1
    camera_trigger: "free"    # realtime: expose at camera_rate on the camera's own clock (step: as each physics state is reached)
    camera_rate: 20.0         # realtime, camera_trigger free: frames per second
    realtime_priority: 60     # realtime: SCHED_FIFO priority of the physics thread (0 = default scheduler)
    camera_priority: 30       # realtime: SCHED_FIFO priority of the camera thread, below policy_node's threads
    success_hold_steps: 10
    publish_sim_truth: true
    lockstep_giveup: 30.0     # s without a command for the current observation: the episode ends as a failure
    action_noise: 0.0         # DART-style actuation noise for demonstration collection (make reproduce sets it)
    setting: "canonical"
