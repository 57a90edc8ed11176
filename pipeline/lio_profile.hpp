#pragma once

#include <string_view>

#include "coprocessor/association_refine.hpp"
#include "coprocessor/budget_select.hpp"
#include "coprocessor/rq_resample.hpp"
#include "dataset/profile.hpp"
#include "host/quantized_update.hpp"
#include "pipeline/central_odometry.hpp"
#include "protocol/messages.hpp"

namespace qlio::pipeline {

/// A full run profile: the dataset conventions and the estimator/front-end settings.
struct LioProfile {
  dataset::DatasetProfile dataset;
  CentralConfig central;
  protocol::QuantizerParams quantizer;          ///< the split's quantizer (section `qlio:`)
  coprocessor::RqResampleConfig resample;       ///< rQ resampling (section `qlio:`)
  coprocessor::AssociationRefineConfig refine;  ///< co-processor re-association (`qlio:`)
  coprocessor::BudgetSelectConfig budget;       ///< MEASUREMENTS byte cap (`qlio:`)
  int motion_samples = 0;     ///< host's IMU motion samples per POSE_RESPONSE (`qlio:`); 0: none
  bool prior_spread = false;  ///< host sends its prior pose covariance (`qlio: prior_spread`)
  /// The split host's point-to-plane variance [m^2]; 0: the central estimator's
  /// laser_point_cov_m2. The split sends ~30x fewer measurements than the central filter uses,
  /// so the central value's inflation for correlated neighbours does not fit it.
  double host_point_var_m2 = 0.0;
  /// The split host's accelerometer noise [(m/s^2)^2], as imu.acc_cov; 0: imu.acc_cov (the
  /// central filter's). The split's 2-bit residuals say less per scan than central's float
  /// ones, so its host leans more on the IMU (docs/qlio.md, "The host's IMU noise").
  double host_acc_cov = 0.0;
  /// How the split host fuses the quantized residuals (`qlio: estimator`).
  host::QuantizedUpdateMethod update_method = host::QuantizedUpdateMethod::kQmap;
  /// The co-processor's plane threshold [m] in the split modes (every one of the k neighbours
  /// within this of the fitted plane); 0: the central mapping.plane_threshold_m.
  double coprocessor_plane_threshold_m = 0.0;
};

/// Loads `config/<name>.yaml` (or a path): the `dataset:` section plus the optional `imu:`,
/// `preprocess:`, `mapping:`, `estimator:` and `qlio:` sections; absent keys keep the CentralConfig
/// defaults, unknown keys and out-of-range values are errors (common::InputError naming the file
/// and key). T_body_lidar comes from the dataset section.
LioProfile load_lio_profile(std::string_view name_or_path);

/// The same from YAML text (for tests); `source` names the document in errors.
LioProfile parse_lio_profile(std::string_view yaml_text, std::string_view source,
                             std::string_view default_name);

}  // namespace qlio::pipeline
