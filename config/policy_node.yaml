# policy_node defaults (docs/policy-node.md). On a robot: clock_mode realtime, enabled false (turn on with
# `ros2 service call /policy_node/enable std_srvs/srv/SetBool "{data: true}"`), and speed limits for your cell.
policy_node:
  ros__parameters:
    clock_mode: "realtime"
    rate_hz: 20.0
    robot_state: "newest"     # realtime: pair each frame with the robot's state when the network acts (frame: the
                              # state stamped with the frame, as in the demonstrations)
    enabled: false
    warmup_observations: 0
    stale_after: 0.085        # realtime: an input stream (points, joint states, end-effector pose) whose newest valid
                              # message arrived longer ago stops the arm (by receive time; docs/safety.md)
    future_tolerance: 0.1     # a header stamp further ahead of this node's clock is refused (clocks not in sync)
    max_stamp_skew: 0.15      # realtime: a frame stamped further than this from the newest joint state is refused
    workspace_margin: 0.1     # object points further outside config/workspace.yaml's box are refused as corrupt
    watchdog_hz: 200.0        # realtime: the safety rule is checked this often between control ticks
    sampling: "mode"
    history: 0                # 0 = the checkpoint's (10); fewer observations of context
    max_linear_speed: 1.0     # m/s per axis: the stand-in's OSC limit (0.05 m per 50 ms step)
    max_angular_speed: 10.0   # rad/s per axis
    seed: 0
    realtime_priority: 50     # SCHED_FIFO for the control timer's thread, as ros2_control's controller manager runs
                              # its loop (needs CAP_SYS_NICE, else a warning; 0 = off): steadier command periods
    inference_priority: 40    # SCHED_FIFO for the inference worker, below the timer's so the timer preempts it
                              # (0 = off): inference then never waits for a CPU behind the rest of the graph
    phase_quantile: 0.99      # trigger timer: the tick waits for this share of frames' commands (0.5 = the typical
                              # frame: slower frames then wait a whole period more)
    prepare_ahead: true       # the next step's transformer work on the earlier steps done between frames (exact)
    torchscript: true         # the per-frame network passes as frozen TorchScript traces (same actions, less time)
    group_masking: "masked"   # random group masking at inference, as in training and in the authors' code (the
                              # shipped checkpoints succeed more often so); "checkpoint" = its own setting (unmasked)
