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
    realtime_priority: 0      # 1-99: SCHED_FIFO for the control timer's thread (CAP_SYS_NICE; README benchmarks:
                              # command period jitter p99 11.7 -> 1.3 ms on the loaded 2-core machine)
