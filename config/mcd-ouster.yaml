# MCD dataset, NTU ATV sequences, Ouster OS1-128 + VN100 (see docs/bag-format.md).
# Other modules add their own top-level sections to this file; `dataset:` is read by
# qlio::dataset::load_dataset_profile.
dataset:
  lidar: ouster                      # ouster | livox
  lidar_topic: /os_cloud_node/points
  imu_topic: /vn100/imu
  lidar_frame_id: os_sensor          # frame_id the bag writer stamps on scans
  imu_frame_id: vn100                # frame_id the bag writer stamps on IMU samples
  lidar_stamp: sweep_end             # sweep_end | sweep_start: what header.stamp marks
  scan_period_s: 0.1
  ouster_columns: 1024
  ouster_rings: 128
  T_body_lidar:                      # LiDAR -> body (VN100): p_body = R * p_lidar + t
    rotation:
      - [0.99993466, 0.00347762, -0.01088997]
      - [0.00358714, -0.99994303, 0.01005352]
      - [-0.01085439, -0.01009192, -0.99989016]
    translation_m: [-0.060649, -0.012838, -0.020493]
