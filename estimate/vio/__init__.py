"""Visual-inertial odometry on GTSAM: the SLAM 3D gaze system's head pose from a camera and an IMU.

- :mod:`estimate.vio.inputs`: what the estimator eats (IMU samples, tracked feature frames, the
  camera model and ``T_imu_cam``), and readers for recorded inputs;
- :mod:`estimate.vio.imu`: IMU noise, GTSAM's combined preintegration parameters, and the static
  start (gravity, gyro bias) that anchors an estimate without ground truth;
- :mod:`estimate.vio.backend`: the smoother: IMU preintegration factors between keyframes and
  smart projection factors on the tracked features.
"""
