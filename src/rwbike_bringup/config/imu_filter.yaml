# Parameters of the IMU complementary filter (`ros2 run rwbike_imu complementary_filter`) in
# the rwbike loop. Load with `--ros-args --params-file <this file>`. Only what the loop
# decides is set here; every other parameter keeps the node's own default (docs/nodes.md
# lists them all, `ros2 param describe imu_filter <name>` too).
# use_sim_time follows the plant's mode (true for lockstep); it is passed on the command line.
/**:
  ros__parameters:
    # No start-up calibration: the simulated bike starts tilted and is balanced from t = 0,
    # so it is never at rest, and a calibration over a slowly moving bike can pass the rest
    # test and learn a wrong gyro bias (the bike then falls after a few seconds). For a
    # robot held still at start-up, the node's default (1.0 s) is right.
    calibration_duration_s: 0.0
    time_constant_s: 1.0             # gyro/accelerometer crossover time constant (s)
    expected_frame_id: imu_link      # raw samples in another frame are refused
