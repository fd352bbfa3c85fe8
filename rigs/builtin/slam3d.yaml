rig: slam3d
description: >
  3D gaze with visual-inertial SLAM. Tobii Pro Glasses 2 (50 Hz gaze) with a RealSense ZR300-style
  fisheye camera and IMU fixed on top; a static Kinect captures the room as a point cloud; OptiTrack
  tracks the head as ground truth. Gaze goes into the world as G_k = T_k_s . T_s_e . G_e and is
  refined to the cloud point nearest the cyclopean line of sight.
paper: "3D gaze estimation with SLAM: 2.9 +/- 1.0 deg over a 4.0 x 3.35 m test area"
devices:
  glasses:
    driver: tobii_glasses2
    description: eye tracker, frame 'glasses' (e)
    settings: {address: "192.168.71.50"}
  slam:
    driver: realsense
    description: fisheye 640x480 mono8 30 Hz + IMU 350 Hz, frame 'slam_cam' (s)
  kinect:
    driver: kinect
    description: static depth + colour 640x480 30 Hz, frame 'kinect' (k)
  optitrack:
    driver: optitrack
    description: head rigid body at 240 Hz, frame 'optitrack'
    settings: {server: "127.0.0.1"}
frames: [world, kinect, slam_cam, scene_cam, glasses, optitrack, head]
transforms:
  - {to: world, from: kinect, translation_m: [0, 0, 0], rotation_xyzw: [0, 0, 0, 1],
     note: "the world frame is the static Kinect's, as in the paper"}
  - {to: glasses, from: scene_cam, translation_m: [0, 0, 0], rotation_xyzw: [0, 0, 1, 0],
     note: "the glasses' frame (x left, y up, z ahead) sits at the scene camera (OpenCV axes): a half turn about z"}
calibrations:
  T_slam_cam_scene_cam:
    file: calibration/slam3d/T_slam_cam_scene_cam.yaml
    procedure: extrinsics
    description: >
      the scene camera in the SLAM camera, which with T_glasses_scene_cam gives T_s_e (seed-1 Eq. 2): a chessboard held still in 10+ poses, seen at
      once by the SLAM fisheye and the glasses' scene camera, each with its factory intrinsics
    options:
      topics: [/slam/image, /glasses/scene]
      names: [slam_cam, scene_cam]
      model: [kannala_brandt, plumb_bob]
      intrinsics: log
      board: "chessboard:9x6:0.06"
  slam_camera_imu:
    file: calibration/slam3d/slam_camera_imu.yaml
    procedure: imu-camera
    description: the fisheye camera's rotation and time offset to its IMU, waving the rig in front of a still board
    options:
      imu_topic: /slam/imu
      camera_topic: /slam/image
      intrinsics: log
      board: "chessboard:9x6:0.06"
  T_kinect_optitrack: calibration/slam3d/T_kinect_optitrack.yaml
