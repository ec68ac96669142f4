# policy_node defaults (DESIGN §5, §10). On a robot: clock_mode realtime, enabled false (turn on with
# `ros2 service call /policy_node/enable std_srvs/srv/SetBool "{data: true}"`), and speed limits for your cell.
policy_node:
  ros__parameters:
    clock_mode: "realtime"
    rate_hz: 20.0
    enabled: false
    warmup_observations: 0
    stale_after: 0.15
    sampling: "mode"
    history: 0                # 0 = the checkpoint's (10); fewer observations of context
    max_linear_speed: 1.0     # m/s per axis: the stand-in's OSC limit (0.05 m per 50 ms step)
    max_angular_speed: 10.0   # rad/s per axis
    seed: 0
    realtime_priority: 50     # SCHED_FIFO for the control timer's thread, as ros2_control's controller manager
                              # (CAP_SYS_NICE, else a warning; 0 = off). README benchmarks, 20 Hz camera: period
                              # jitter p99 at the node 1.0-1.2 ms with it, 1.5-1.6 ms without
    inference_priority: 40    # SCHED_FIFO for the inference worker, below the timer's (CAP_SYS_NICE, else a
                              # warning; 0 = off). README benchmarks, 2026-12-17, runs interleaved with 0: all
                              # three realtime bars in 10 of 15 runs against 0 of 12; tick p99 <= 10 ms in 11 of 15
    phase_quantile: 0.99      # trigger timer: the tick waits for this share of frames' commands (0.5 = the typical
                              # frame; README benchmarks: camera stamp -> command p99 88 ms at 0.5, ~45-50 at 0.99)
    prepare_ahead: true       # the next step's transformer work on the earlier steps done between frames (exact)
    torchscript: true         # the per-frame network passes as frozen TorchScript traces (same actions; README
                              # benchmarks, same hour: in-graph tick median 8.8 -> 7.0 ms, p99 22.9 -> 17.6)
    group_masking: "masked"   # random group masking at inference, as in training and in the authors' code: README
                              # closed loop, shipped checkpoints, 3 seeds x 20 episodes: stack canonical 86.7 %
                              # against 73.3 % unmasked; "checkpoint" = the checkpoint's own setting (unmasked)
