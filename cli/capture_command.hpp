#pragma once
// `qlio capture analyze|compare`: the edge of the capture analysis (captures/): file reading, the
// link spec, output. Also used by the run report.

#include <filesystem>
#include <string>
#include <string_view>

#include "captures/capture_analysis.hpp"

namespace qlio::cli {

/// The link spec for a capture: `spec` when given, else the "link" of a report.json (or
/// link_report.json) next to the capture. Throws common::InputError when there is none.
std::string capture_link_spec(const std::filesystem::path& capture, const std::string& spec);

/// Reads and analyses a capture over the link `spec` (see capture_link_spec). Throws
/// common::InputError naming the file and the problem (a bad spec under `link_option`).
captures::CaptureAnalysis analyze_capture_file(const std::filesystem::path& capture,
                                               const std::string& spec,
                                               const captures::AnalysisConfig& base = {},
                                               std::string_view link_option = "--link");

}  // namespace qlio::cli
