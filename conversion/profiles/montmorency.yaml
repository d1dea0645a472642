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
# Below: only what differs from the converter's defaults (conversion/profile.py). Those hold for
# this robot too: TF frames base_link, velodyne, imu_link, camera_link; the refinement seeded by
# constant velocity; 64 x 64 heightmaps over 2 m; 64 px images; command_timeout 0.5 s, the
# Husky's cmd_vel timeout.
# Extrinsics: pose of each sensor in base_link, [x, y, z, qw, qx, qy, qz] (m); all are read from
# /tf_static. The Husky's top plate puts the HDL-32E about 0.7 m above base_link; check against
# the bag's TF, and set `extrinsics: {lidar: [...]}` if the bags lack it.
# Scans decoded out to 80 m, the HDL-32E's range (default 60 m).
lidar: {max_range: 80.0}
# The registration skips the points within 1.5 m of the lidar (default 1 m).
odometry: {min_range: 1.5}
