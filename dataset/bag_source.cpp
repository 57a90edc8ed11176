#include "dataset/bag_source.hpp"

#include <fmt/format.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>

#include <limits>
#include <map>
#include <set>
#include <span>
#include <utility>

#include "common/error.hpp"
#include "dataset/bag_validate.hpp"
#include "dataset/ros_decode.hpp"
#include "dataset/ros_messages.hpp"

namespace qlio::dataset {
namespace {

using common::InputError;

enum class Role { kLidar, kImu };

const ros_msg::TypeInfo& expected_type(Role role, common::LidarKind lidar) {
  if (role == Role::kImu) return ros_msg::kImuType;
  if (lidar == common::LidarKind::kOuster) return ros_msg::kPointCloud2Type;
  return ros_msg::kCustomMsgType;
}

/// One (bag, topic) message stream with its decoded head event.
struct Stream {
  std::string bag;
  std::string topic;
  Role role = Role::kImu;
  std::unique_ptr<rosbag::View> view;
  rosbag::View::iterator it;
  uint64_t read = 0;  ///< messages decoded so far
  std::optional<common::SensorEvent> head;
  common::Stamp last{std::numeric_limits<int64_t>::min()};
  ros::Time begin, end;  ///< the bag's record times of the topic
};

/// Sort key of a head event: time, then IMU before a scan at the same time.
std::pair<common::Stamp, int> key(const Stream& s) {
  return {common::available_at(*s.head), s.role == Role::kImu ? 0 : 1};
}

std::string list_topics(const std::map<std::string, std::vector<std::string>>& topics_by_bag) {
  std::string out;
  for (const auto& [bag, topics] : topics_by_bag) {
    std::string list;
    for (const auto& t : topics) list += (list.empty() ? "" : ", ") + t;
    out += fmt::format("{}{}: {}", out.empty() ? "" : "; ", bag, list.empty() ? "(none)" : list);
  }
  return out;
}

void check_connection(const std::string& bag, const rosbag::ConnectionInfo& c,
                      const ros_msg::TypeInfo& expected) {
  if (c.datatype != expected.datatype) {
    throw InputError(fmt::format("bag {}: topic {} has type {}, expected {}", bag, c.topic,
                                 c.datatype, expected.datatype));
  }
  if (c.md5sum != expected.md5) {
    throw InputError(
        fmt::format("bag {}: topic {} has {} with md5 {}, expected {} (a different "
                    "version of the message)",
                    bag, c.topic, c.datatype, c.md5sum, expected.md5));
  }
}

std::unique_ptr<rosbag::Bag> open_bag(const std::string& path) {
  auto bag = std::make_unique<rosbag::Bag>();
  try {
    bag->open(path, rosbag::bagmode::Read);
  } catch (const std::exception& e) {
    throw InputError(fmt::format("bag {}: rosbag cannot open it: {}", path, e.what()));
  }
  return bag;
}

}  // namespace

struct BagSource::Impl {
  DatasetProfile profile;
  BagSourceConfig config;
  std::vector<std::string> paths;
  std::vector<std::unique_ptr<rosbag::Bag>> bags;
  std::vector<BagTopic> topics;
  std::vector<Stream> streams;
  std::vector<uint8_t> buffer;
  uint32_t max_message_bytes = 0;
  bool primed = false;

  const std::string& topic_of(Role role) const {
    return role == Role::kLidar ? profile.lidar_topic : profile.imu_topic;
  }
  void add_bag(const std::string& path, std::map<std::string, std::vector<std::string>>& seen);
  void add_stream(const std::string& path, const rosbag::Bag& bag, Role role);
  void require_topic(Role role, const std::map<std::string, std::vector<std::string>>& seen) const;
  void advance(Stream& s);
  common::SensorEvent decode(Role role, std::span<const uint8_t> bytes) const;
  common::LidarScan to_scan(DecodedLidar&& decoded) const;
  /// Throw InputError without the bag and topic (advance() adds them).
  std::span<const uint8_t> read_message(const Stream& s);
  [[noreturn]] void fail(const Stream& s, const std::string& problem) const;
};

void BagSource::Impl::add_bag(const std::string& path,
                              std::map<std::string, std::vector<std::string>>& seen) {
  const BagFileSummary summary = validate_bag_file(path, config.verify_compressed_chunks);
  max_message_bytes = std::max(max_message_bytes, summary.max_chunk_uncompressed_bytes);
  bags.push_back(open_bag(path));
  const rosbag::Bag& bag = *bags.back();
  try {
    rosbag::View all(bag);
    auto& names = seen[path];
    for (const rosbag::ConnectionInfo* c : all.getConnections()) {
      names.push_back(fmt::format("{} [{}]", c->topic, c->datatype));
      for (const Role role : {Role::kLidar, Role::kImu}) {
        if (c->topic == topic_of(role))
          check_connection(path, *c, expected_type(role, profile.lidar));
      }
    }
    add_stream(path, bag, Role::kLidar);
    add_stream(path, bag, Role::kImu);
  } catch (const InputError&) {
    throw;
  } catch (const std::exception& e) {
    throw InputError(fmt::format("bag {}: cannot read its index: {}", path, e.what()));
  }
}

void BagSource::Impl::add_stream(const std::string& path, const rosbag::Bag& bag, Role role) {
  Stream s;
  s.bag = path;
  s.topic = topic_of(role);
  s.role = role;
  s.view = std::make_unique<rosbag::View>(bag, rosbag::TopicQuery(s.topic));
  if (s.view->getConnections().empty()) return;
  s.it = s.view->begin();
  s.begin = s.view->getBeginTime();
  s.end = s.view->getEndTime();
  for (const auto& other : streams) {
    // Bags split in time are merged; the same data twice would be read twice.
    const bool same_span = other.begin == s.begin && other.end == s.end;  // one instant too
    if (other.topic == s.topic && (same_span || (other.begin < s.end && s.begin < other.end))) {
      throw InputError(
          fmt::format("bags {} and {} both hold topic {} over the same time ({:.3f}-{:.3f} s and "
                      "{:.3f}-{:.3f} s): give each recording once",
                      other.bag, path, s.topic, other.begin.toSec(), other.end.toSec(),
                      s.begin.toSec(), s.end.toSec()));
    }
  }
  topics.push_back({path, s.topic, expected_type(role, profile.lidar).datatype, s.view->size()});
  streams.push_back(std::move(s));
}

void BagSource::Impl::require_topic(
    Role role, const std::map<std::string, std::vector<std::string>>& seen) const {
  const std::string& topic = topic_of(role);
  for (const auto& s : streams) {
    if (s.topic == topic) return;
  }
  throw InputError(fmt::format("no bag has the {} topic {} of profile {} (the bags have {})",
                               role == Role::kLidar ? "lidar" : "IMU", topic, profile.name,
                               list_topics(seen)));
}

void BagSource::Impl::fail(const Stream& s, const std::string& problem) const {
  throw InputError(
      fmt::format("bag {}: topic {}, message {}: {}", s.bag, s.topic, s.read + 1, problem));
}

std::span<const uint8_t> BagSource::Impl::read_message(const Stream& s) {
  const rosbag::MessageInstance& m = *s.it;
  const uint32_t size = m.size();
  if (size > max_message_bytes) {
    throw InputError(
        fmt::format("record claims {} bytes, more than any chunk of the bag holds", size));
  }
  buffer.resize(size);
  ros::serialization::OStream out(buffer.data(), size);
  m.write(out);
  return {buffer.data(), size};
}

common::LidarScan BagSource::Impl::to_scan(DecodedLidar&& decoded) const {
  common::LidarScan scan = std::move(decoded.scan);
  const int64_t period_ns = profile.scan_period_ns();
  if (profile.lidar_stamp == LidarStamp::kSweepEnd) {
    scan.end = decoded.header.stamp;
    scan.start = scan.end.plus_ns(-period_ns);
  } else {
    scan.start = decoded.header.stamp;
    scan.end = scan.start.plus_ns(period_ns);
  }
  return scan;
}

common::SensorEvent BagSource::Impl::decode(Role role, std::span<const uint8_t> bytes) const {
  if (role == Role::kImu) return decode_imu(bytes).imu;
  if (profile.lidar == common::LidarKind::kLivox) return to_scan(decode_livox_custom_msg(bytes));
  DecodedLidar cloud = decode_point_cloud2(bytes);
  return to_scan(std::move(cloud));
}

void BagSource::Impl::advance(Stream& s) {
  s.head.reset();
  try {
    if (s.it == s.view->end()) return;
    s.head = decode(s.role, read_message(s));
    ++s.it;
  } catch (const InputError& e) {  // a decoder's message, without the bag and topic
    fail(s, e.what());
  } catch (const std::exception& e) {
    fail(s, fmt::format("cannot read it (corrupt bag?): {}", e.what()));
  }
  const common::Stamp t = common::available_at(*s.head);
  if (t < s.last) {
    fail(s, fmt::format("time goes backwards ({} ns after {} ns)", t.ns, s.last.ns));
  }
  s.last = t;
  ++s.read;
}

BagSource::BagSource(const std::vector<std::filesystem::path>& bag_paths,
                     const DatasetProfile& profile, const BagSourceConfig& config)
    : impl_(std::make_unique<Impl>()) {
  if (bag_paths.empty()) throw InputError("bag source: no bag files given");
  impl_->profile = profile;
  impl_->config = config;
  std::map<std::string, std::vector<std::string>> seen;
  std::set<std::filesystem::path> given;
  for (const auto& path : bag_paths) {
    std::error_code ec;
    const auto canonical = std::filesystem::weakly_canonical(path, ec);
    if (!given.insert(ec ? path : canonical).second) {
      throw InputError(fmt::format("bag {} is given twice", path.string()));
    }
    impl_->paths.push_back(path.string());
    impl_->add_bag(path.string(), seen);
  }
  impl_->require_topic(Role::kLidar, seen);
  impl_->require_topic(Role::kImu, seen);
}

BagSource::~BagSource() = default;
BagSource::BagSource(BagSource&&) noexcept = default;
BagSource& BagSource::operator=(BagSource&&) noexcept = default;

std::optional<common::SensorEvent> BagSource::next() {
  if (!impl_->primed) {
    for (auto& s : impl_->streams) impl_->advance(s);
    impl_->primed = true;
  }
  Stream* best = nullptr;
  for (auto& s : impl_->streams) {
    if (s.head && (best == nullptr || key(s) < key(*best))) best = &s;
  }
  if (best == nullptr) return std::nullopt;
  common::SensorEvent event = std::move(*best->head);
  impl_->advance(*best);
  return event;
}

std::string BagSource::describe() const {
  std::string bags;
  for (const auto& p : impl_->paths) bags += (bags.empty() ? "" : " + ") + p;
  return fmt::format("bag {} ({})", bags, impl_->profile.name);
}

const std::vector<BagTopic>& BagSource::topics() const { return impl_->topics; }

}  // namespace qlio::dataset
