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
frames: {base: base_link, lidar: velodyne, imu: imu_link, camera: camera_link}
extrinsics: {}   # all from /tf_static
lidar: {model: HDL32E, min_range: 1.0, max_range: 60.0}
odometry: {voxel_size: 1.0, max_range: 40.0, min_range: 1.0, deskew: true}
refinement: {enabled: true, voxel_size: 0.3, map_voxel_size: 0.25, map_scans: 10, max_correspondence: 0.5, max_range: 25.0}
heightmap: {cells: 64, size_m: 2.0, map_radius_m: 2.5, max_scans: 60}
camera: {image_size: 64}
command_timeout: 0.5
# Terrain class names in index order (truth.terrain); the simulator's TERRAIN_CLASSES.txt.
terrain_classes: [packed_soil, rock, moss, mud, ice]
