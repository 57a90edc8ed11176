# MCD dataset, NTU ATV sequences, Livox Mid-70 + VN100 (see docs/bag-format.md).
# Other modules add their own top-level sections to this file; `dataset:` is read by
# qlio::dataset::load_dataset_profile.
dataset:
  lidar: livox                       # ouster | livox
  lidar_topic: /livox/lidar
  imu_topic: /vn100/imu
  lidar_frame_id: livox_frame        # frame_id the bag writer stamps on scans
  imu_frame_id: vn100                # frame_id the bag writer stamps on IMU samples
  lidar_stamp: sweep_start           # sweep_end | sweep_start: what header.stamp marks
  scan_period_s: 0.1
  T_body_lidar:                      # LiDAR -> body (VN100): p_body = R * p_lidar + t
    rotation:
      - [0.99985813, -0.00022582, -0.01684238]
      - [-0.00017111, -0.99999471, 0.00324946]
      - [-0.01684302, -0.00324612, -0.99985288]
    translation_m: [-0.010515, -0.008990, 0.037356]
