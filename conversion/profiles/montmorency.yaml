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
odometry: {voxel_size: 1.0, max_range: 40.0, min_range: 1.5, deskew: true}
refinement: {enabled: true, voxel_size: 0.3, map_voxel_size: 0.25, map_scans: 10, max_correspondence: 0.5, max_range: 25.0}
heightmap: {cells: 64, size_m: 2.0, map_radius_m: 2.5, max_scans: 60}
camera: {image_size: 64}
command_timeout: 0.5   # the Husky's cmd_vel timeout
