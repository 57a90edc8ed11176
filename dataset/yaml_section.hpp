#pragma once

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <yaml-cpp/yaml.h>

#include <array>
#include <filesystem>
#include <set>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "common/error.hpp"

namespace qlio::dataset {

/// Reads one top-level section of a profile YAML with errors that name the document, the section
/// and the key ("config/mcd-ouster.yaml: imu.acc_cov: cannot read 'x' as a number"). For the
/// edge parsers only; the cores take plain config structs.
class YamlSection {
 public:
  YamlSection(std::string source, std::string section)
      : source_(std::move(source)), section_(std::move(section)) {}

  [[noreturn]] void fail(std::string_view key, std::string_view problem) const {
    throw common::InputError(fmt::format("{}: {}.{}: {}", source_, section_, key, problem));
  }
  [[noreturn]] void fail_section(std::string_view problem) const {
    throw common::InputError(fmt::format("{}: {}: {}", source_, section_, problem));
  }

  template <typename T>
  T scalar(std::string_view key, const YAML::Node& node) const {
    if (!node.IsScalar()) fail(key, "expected a scalar value");
    try {
      return node.as<T>();
    } catch (const YAML::Exception&) {
      fail(key, fmt::format("cannot read '{}' as {}", node.Scalar(), type_name<T>()));
    }
  }

  /// A finite number in [lo, hi].
  double number_in(std::string_view key, const YAML::Node& node, double lo, double hi) const {
    const auto value = scalar<double>(key, node);
    if (!(value >= lo && value <= hi)) {
      fail(key, fmt::format("must be in [{}, {}] (got {})", lo, hi, node.Scalar()));
    }
    return value;
  }

  std::vector<double> number_list(std::string_view key, const YAML::Node& node, size_t size) const {
    if (!node.IsSequence() || node.size() != size) {
      fail(key, fmt::format("expected a list of {} numbers", size));
    }
    std::vector<double> values;
    for (const auto& item : node) values.push_back(scalar<double>(key, item));
    return values;
  }

  void reject_unknown_keys(std::string_view where, const YAML::Node& map,
                           const std::set<std::string>& known) const {
    for (const auto& entry : map) {
      const auto key = entry.first.as<std::string>();
      if (known.count(key) != 0) continue;
      std::string valid;
      for (const auto& k : known) valid += (valid.empty() ? "" : ", ") + k;
      fail(where.empty() ? key : fmt::format("{}.{}", where, key),
           fmt::format("unknown key (valid keys: {})", valid));
    }
  }

  /// The document's own sections: "SOURCE: unknown top-level section 'x' (valid: ...)".
  void reject_unknown_top_level(const YAML::Node& root, const std::set<std::string>& known) const {
    for (const auto& entry : root) {
      const std::string key = entry.first.IsScalar() ? entry.first.Scalar() : "(complex key)";
      if (known.count(key) != 0) continue;
      throw common::InputError(fmt::format("{}: unknown top-level section '{}' (valid: {})",
                                           source_, key, fmt::join(known, ", ")));
    }
  }

  template <typename Enum, size_t N>
  Enum parse_enum(std::string_view key, const YAML::Node& node,
                  const std::array<std::pair<std::string_view, Enum>, N>& names) const {
    const std::string value = scalar<std::string>(key, node);
    for (const auto& [name, e] : names) {
      if (value == name) return e;
    }
    std::string valid;
    for (const auto& [name, e] : names) valid += (valid.empty() ? "" : ", ") + std::string(name);
    fail(key, fmt::format("unknown value '{}' (valid: {})", value, valid));
  }

  const std::string& source() const { return source_; }

 private:
  template <typename T>
  static constexpr std::string_view type_name() {
    if constexpr (std::is_floating_point_v<T>) return "a number";
    if constexpr (std::is_same_v<T, bool>) return "true or false";
    if constexpr (std::is_integral_v<T>) return "a non-negative integer";
    return "a string";
  }

  std::string source_, section_;
};

/// Parses a whole YAML document, wrapping syntax errors as InputError naming `source`. A key
/// given twice in one map is an error too (YAML forbids it; yaml-cpp would keep the first).
YAML::Node parse_yaml_document(std::string_view yaml_text, std::string_view source);

/// Reads a text file (a profile); InputError naming the path if it cannot be opened.
std::string read_profile_text(const std::filesystem::path& path);

/// Resolves a profile argument: a bare name like `mcd-ouster` means
/// `<dataset_config_dir()>/mcd-ouster.yaml`; anything with a '/' or a .yaml/.yml ending is a
/// file path. InputError (listing the available profiles) when the file does not exist.
std::filesystem::path resolve_profile_path(std::string_view name_or_path);

}  // namespace qlio::dataset
