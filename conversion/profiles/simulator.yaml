# Profile for the bags written by `forestdata simulate` (see the bag contract in the simulator's docs).
name: simulator
robot: husky (simulated)
topics:
  lidar:
    topic: /velodyne_packets
    types: [velodyne_msgs/msg/VelodyneScan, sensor_msgs/msg/PointCloud2]
    required: true
  camera:
    topic: /camera/image_raw/compressed
    types: [sensor_msgs/msg/CompressedImage]
  imu:
    topic: /imu/data
    types: [sensor_msgs/msg/Imu]
    required: true
  command:
    topic: /cmd_vel
    types: [geometry_msgs/msg/Twist]
    required: true
  wheel_odometry:
    topic: /husky_velocity_controller/odom
    types: [nav_msgs/msg/Odometry]
    match_by_type: false
  ground_truth:
    topic: /ground_truth/odom
    types: [nav_msgs/msg/Odometry]
  terrain:
    topic: /ground_truth/terrain
    types: [std_msgs/msg/String]
  tf_static:
    topic: /tf_static
    types: [tf2_msgs/msg/TFMessage]
# Below: only what differs from the converter's defaults (conversion/profile.py); the bags'
# /tf_static holds every extrinsic.
# Terrain class names in index order (truth.terrain); the simulator's TERRAIN_CLASSES.txt.
terrain_classes: [packed_soil, rock, moss, mud, ice, snow]
