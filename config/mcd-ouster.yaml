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

# Estimator and front end (FAST-LIO semantics; the paper's values, datasets.md).
imu:
  acc_cov: 6.0e-2          # accelerometer noise, per-sample variance [(m/s^2)^2]
  gyr_cov: 5.0e-3          # gyroscope noise [(rad/s)^2]
  b_acc_cov: 8.0e-5        # accelerometer bias random walk
  b_gyr_cov: 3.0e-6        # gyroscope bias random walk
  init_samples: 20         # static samples averaged by the initializer
preprocess:
  blind_m: 0.5
  det_range_m: 150.0
  point_filter_num: 4      # keep every 4th return (FAST-LIO's Ouster launch files)
mapping:
  scan_voxel_m: 0.4        # scan downsampling leaf
  map_voxel_m: 0.4         # map insertion box
  ivox_resolution_m: 0.5   # hash grid cell
  ivox_capacity_voxels: 1000000
  ivox_neighborhood: nearby7
  knn_max_dist2_m2: 5.0
  plane_threshold_m: 0.1
  laser_point_cov_m2: 0.001
  threads: 1
estimator:
  max_iteration: 3
  convergence_eps: 0.001
# The QLIO split (paper Sec. III-IV; the authors' code for what the paper leaves open).
qlio:
  l_p: 12                  # bits per point coordinate
  l_n: 3                   # bits per rQ axis (512 buckets)
  l_z: 2                   # bits per residual
  r_max_m: 200.0           # point range (-r_max, r_max)
  r_thr_m: 0.08            # residual range |z| < r_thr (the authors' gate: 2 x thr)
  r_gate_m: 0.0            # gate = r_thr, the paper's closed quantizer (2 cm cells, r_thr 0.04 and
                           # r_gate 0.08: day02 1.11x central over 5 noise realizations, 0.99x so)
  rq_mode: normal          # normal (unit normal + signed residual) or residual (n = z u)
  ds0_m: 0.4               # rQ resampling base voxel ds_0
  alpha: 0.0               # rQ resampling distance penalty (paper: 1.2); 0: the 2 ds_0 voxels are the candidates of the cap
  seed: 1                  # rQ resampling pick
  max_message_bytes: 1500  # MEASUREMENTS cap per scan, filled by D-optimal selection (0: no cap)
  motion_samples: 4        # host IMU poses per POSE_RESPONSE for undistortion (0: constant velocity, the paper)
  refine_iterations: 3     # co-processor re-association steps (0: the paper's single association)
  prior_spread: true       # host sends its prior pose covariance; the re-association is regularized by it
  host_point_var_m2: 3.0e-4  # split host's point-to-plane variance (0: estimator.laser_point_cov_m2)
