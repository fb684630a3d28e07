# Parameters of the simulated plant (`ros2 run rwbike_plant sim`) in the rwbike loop.
# Load with `--ros-args --params-file <this file>`. Every value here is the node's own
# default, restated because the loop depends on it: what the run is and what must agree with
# the controller (controller.yaml: the same control_period_s, voltage_limit_v =
# supply_voltage_v); tune here. control_period_s is one parameter of plant and controller
# alike, its default the contract's CONTROL_PERIOD_S (rwbike_msgs_py.timing; tests check
# that these files restate the nodes' defaults); a lockstep plant refuses to start on a
# controller with another value. The model parameters (the preset's), the sensor noise and
# bias keep the node's own defaults; docs/nodes.md lists every parameter.
# mode, initial_tilt_deg and duration_s are what a run usually changes: the launch file and
# rwbike_bringup.loop pass them on the command line, which overrides this file.
/**:
  ros__parameters:
    mode: realtime            # realtime (wall clock) | lockstep (owns /clock); read-only
    preset: paper             # paper | table1; read-only
    initial_tilt_deg: 2.0     # read-only
    control_period_s: 0.01    # δ (s), one command per period (lockstep): as the controller's
    start_time_s: 1.0         # lockstep: simulated time of the first period (s)
    duration_s: 0.0           # stop after this much simulated time (s); 0 = run until stopped
    physics_step_s: 0.001     # RK4 step (s), as the offline closed loop
    imu_rate_hz: 200.0
    encoder_rate_hz: 100.0
    truth_rate_hz: 100.0
    supply_voltage_v: 12.0    # commands are clipped to +- this (V)
    noise_seed: 0             # same seed, same sensor noise: lockstep runs repeat exactly
    wait_for: auto            # auto | ideal | imu: which subscribers make the controller "there"
    hold_until_controller: true  # hold the bike still until the controller is ready (and acts)
    min_hold_s: 1.5           # ... and at least this long: the filter calibrates meanwhile
