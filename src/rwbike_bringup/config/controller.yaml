# Parameters of the controller node (`ros2 run rwbike_control controller`) in the rwbike
# loop: every value here is the node's own default, restated; tune here. Load with
# `--ros-args --params-file <this file>`; docs/nodes.md describes every parameter.
# `/**` matches the node whatever its name or namespace. Doubles must be written as doubles
# (`12.0`, not `12`): a parameter's type is fixed by its default.
# use_sim_time is not set here: it follows the plant's mode (true for lockstep), which the
# launch file and rwbike_bringup.loop pass on the command line.
/**:
  ros__parameters:
    strategy: lqr            # lqr | lmpc | nmpc; switchable at run time (bumpless)
    sensing: imu             # imu (imu/data + wheel/joint_states) | ideal (state/true); read-only
    control_period_s: 0.01   # δ (s): contract CONTROL_PERIOD_S, the same parameter as the plant's; read-only
    preset: paper            # design model: paper | table1
    q_diag: [1000.0, 0.0, 0.001, 0.0]  # Q = diag(q_diag) for [tilt, tilt_rate, wheel_angle, wheel_speed]
    r: 10.0                  # R (> 0)
    horizon: 5               # MPC horizon N (1..50)
    voltage_limit_v: 12.0    # |V| <= voltage_limit_v (0 < v <= 24)
    lmpc_solver: daqp        # daqp (dual active set) | osqp; switchable at run time (rebuild)
    nmpc_solver: rti         # rti (1 Gauss-Newton SQP step per tick) | rti_c (the same, QP data compiled to C; needs cc) | sqp (CasADi sqpmethod + qrqp, converged) | ipopt
    lockstep_wait_timeout_s: 0.5  # lockstep: max wall wait of a tick for its samples (s)
    # Supervisor (read-only): arming, stale input, solve deadline, fall detection.
    auto_arm: true           # arm by itself when the data is fresh and the bike near upright
    arm_tilt_limit_deg: 5.0  # arming needs |tilt| below this (deg)
    recoverable_tilt_deg: 3.5  # a stale-input fault clears by itself only within this (deg)
    stale_timeout_s: 0.05    # input older than this (node clock, s) -> 0 V and a fault
    solve_budget_fraction: 0.7  # a solve longer than this share of the period -> LQR
    fall_tilt_limit_deg: 25.0  # |tilt| beyond this (deg) for fall_time_s -> FALLEN, 0 V
    fall_time_s: 0.1
    fault_injection: none    # TEST TOOL ONLY: none | fail | slow (solves fail / overrun)
    diagnostics_period_s: 1.0  # /diagnostics period, wall clock (s); read-only
