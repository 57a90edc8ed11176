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

# Estimator and front end (FAST-LIO semantics; the paper's values, datasets.md).
imu:
  acc_cov: 6.0e-2
  gyr_cov: 5.0e-3
  b_acc_cov: 8.0e-5
  b_gyr_cov: 3.0e-6
  init_samples: 20
preprocess:
  blind_m: 0.5
  det_range_m: 100.0
  point_filter_num: 3      # keep every 3rd return (FAST-LIO's Livox launch files)
mapping:
  scan_voxel_m: 0.2
  map_voxel_m: 0.2
  ivox_resolution_m: 0.5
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
  r_thr_m: 0.04            # residual quantizer range: l_z = 2 cells of 2 cm, about the range noise
  r_gate_m: 0.3            # residual gate |z| < r_gate; the end cells saturate up to it (0: r_thr, the paper;
                           # 0.1 dropped the large residuals at the prior: bench/README.md)
  rq_mode: normal          # normal (unit normal + signed residual) or residual (n = z u)
  # dither unset: off. Subtractive dither of the residual code helps day10 (paired 0.97) and is
  # neutral over the six sequences (1.00); with max_message_bytes 3000 as well day10 reads 1.08x
  # (paired 0.93) but day02 1.07x on fresh realizations (bench/README.md, "Fresh realizations")
  ds0_m: 0.4               # rQ resampling base voxel ds_0
  alpha: 0.0               # rQ resampling distance penalty (paper: 1.2); 0: the 2 ds_0 voxels are the candidates of the cap
  seed: 1                  # rQ resampling pick
  max_message_bytes: 1500  # MEASUREMENTS cap per scan, filled by D-optimal selection (0: no cap)
  motion_samples: 4        # host IMU poses per POSE_RESPONSE for undistortion (0: constant velocity, the paper)
  refine_iterations: 3     # co-processor re-association steps (0: the paper's single association)
  prior_spread: true       # host sends its prior pose covariance; the re-association is regularized by it
  # plane_threshold_m unset: mapping's 0.1, as central (0.05 for the split alone reads 0.94-1.00x
  # central, but central gains as much from it: the same front end on both sides, bench/README.md)
  # residual_anchor unset: prior (refined, exact for the host's model at the re-association's pose,
  # was worse on night04/night08: bench/README.md)
  # The host's update: the moment match of eq_QMAP one measurement at a time (qmap: the paper's
  # batch pass, which over-corrects), with sigma^2 at the residuals' measured spread (1.7 cm; unset:
  # the estimator's laser_point_cov_m2, 0.001). Together 0.970x the batch pass's ATE paired over
  # 160 realizations of the six sequences; either alone was no better (bench/README.md).
  estimator: qmap-seq
  host_point_var_m2: 0.0003
