rig: hri_kinect
description: >
  Bayesian hierarchy for gaze in human-robot interaction. A Kinect on the robot head sees the
  subject walk from 3 m to 1.5 m; facial features from RGB-D feed context-weighted submodels
  (rough head pose, feature head pose, eye gaze, prediction). An Optotrak Certus gives the head
  pose ground truth.
paper: "A Bayesian hierarchy for robust gaze estimation in human-robot interaction"
devices:
  kinect:
    driver: kinect
    description: RGB-D 640x480 at 30 Hz on the robot head, depth registered to colour (hri_features needs it)
    settings: {registration: true}
    sim_settings: {scenario: hri_kinect}
  optotrak:
    driver: optotrak
    description: head rigid body at 100 Hz
    sim_settings: {scenario: hri_kinect}
frames: [robot_head, kinect, optotrak, head]
calibrations:
  T_robot_head_kinect: calibration/hri_kinect/T_robot_head_kinect.yaml
  T_robot_head_optotrak: calibration/hri_kinect/T_robot_head_optotrak.yaml
