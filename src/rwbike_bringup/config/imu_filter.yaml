# Parameters of the IMU filter (`ros2 run rwbike_imu complementary_filter`, node imu_filter) in
# the rwbike loop. Load with `--ros-args --params-file <this file>`. Every value here is the
# node's own default, restated where the loop depends on it; tune here. The other parameters
# keep the node's defaults (docs/nodes.md lists them all, `ros2 param describe imu_filter
# <name>` too). use_sim_time follows the plant's mode (true for lockstep); it is passed on the
# command line.
/**:
  ros__parameters:
    # The tilt estimator: kalman (bias learnt as a state, the accelerometer corrected for the
    # frame's rotation) or complementary; docs/estimation.md says how to choose.
    estimator: kalman
    # complementary only: start-up calibration of the gyro bias (s): the plant holds the
    # bike still until the controller is ready, and the controller does not act on the
    # filter's output until the calibration is done; a window over a moving bike is refused
    # and repeated. (The Kalman filter learns the bias on the held bike in about 0.65 s.)
    calibration_duration_s: 1.0
    time_constant_s: 1.0             # complementary: gyro/accelerometer crossover (s)
    expected_frame_id: imu_link      # raw samples in another frame are refused
