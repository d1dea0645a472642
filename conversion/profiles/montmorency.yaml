# Profile for the Montmorency forest logs: Clearpath Husky, Velodyne HDL-32E raw packets, ROS 1.
# The camera / IMU / command topic names of those bags are not documented publicly: roles whose
# name is not in a bag are matched by message type (when exactly one topic has an accepted type).
# Run `forestdata inspect BAG --profile montmorency` and set the names it suggests here.
name: montmorency
robot: clearpath husky
topics:
  lidar:
    topic: /velodyne_packets
    types: [velodyne_msgs/msg/VelodyneScan]
    required: true
  camera:
    topic: /camera/image_raw/compressed
    types: [sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image]
  imu:
    topic: /imu/data
    types: [sensor_msgs/msg/Imu]
    required: true
  command:
    topic: /cmd_vel
    types: [geometry_msgs/msg/Twist, geometry_msgs/msg/TwistStamped]
    required: true
  wheel_odometry:
    topic: /husky_velocity_controller/odom
    types: [nav_msgs/msg/Odometry]
    match_by_type: false
  tf_static:
    topic: /tf_static
    types: [tf2_msgs/msg/TFMessage]
frames: {base: base_link, lidar: velodyne, imu: imu_link, camera: camera_link}
# Pose of each sensor in base_link, [x, y, z, qw, qx, qy, qz] (m). Left out: read from /tf_static.
# The Husky's top plate puts the HDL-32E about 0.7 m above base_link; check against the bag's TF.
extrinsics: {}
lidar: {model: HDL32E, min_range: 1.0, max_range: 80.0}
# kiss-icp (--no-refine, or refinement.seed: kiss_icp) and scan selection; ranges in m.
odometry: {voxel_size: 1.0, max_range: 40.0, min_range: 1.5, deskew: true}
# Scan-to-local-map point-to-plane registration (conversion/odometry.py). seed: how each scan is
# deskewed and predicted, constant_velocity (the last refined motion) or kiss_icp (kiss-icp with the
# odometry settings above first: about twice the odometry time). Distances in m.
refinement:
  enabled: true
  seed: constant_velocity
  voxel_size: 0.3          # m, scan voxel for the registration
  map_voxel_size: 0.25     # m, local map voxel
  map_scans: 10            # keyframes in the local map
  keyframe_m: 0.5          # m moved, or
  keyframe_deg: 5.0        # degrees turned, since the last keyframe: a scan joins the map
  rebuild_every: 1         # keyframes between rebuilds of the map and its normals
  max_iterations: 12       # ICP iterations per scan
  max_correspondence: 0.5  # m, also the Tukey kernel width
  max_range: 25.0          # m, scan points used
# Heightmap: cells x cells over size_m (m), from a rolling map of the last max_scans scans, each
# cropped to map_radius_m (m) around the robot, binned on a fine_m (m) grid (finer than the
# heightmap cell: 2 m / 64 = 0.031 m) that wraps around every window_m (m).
heightmap: {cells: 64, size_m: 2.0, map_radius_m: 2.5, max_scans: 60, fine_m: 0.015, window_m: 10.0}
camera: {image_size: 64}
command_timeout: 0.5   # the Husky's cmd_vel timeout
