#include "dataset/bag_validate.hpp"

#include <fmt/format.h>
#include <rosbag/chunked_file.h>

#include <algorithm>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "common/error.hpp"

namespace qlio::dataset {
namespace {

using common::InputError;

constexpr std::string_view kMagic = "#ROSBAG V2.0\n";
constexpr std::string_view kMagicPrefix = "#ROSBAG V";
constexpr uint32_t kMaxRecordHeaderBytes = 1u << 20;     // record headers hold a few short fields
constexpr uint32_t kMaxConnectionDataBytes = 64u << 20;  // connection header incl. definition
constexpr uint32_t kIndexEntryBytes = 12;                // time (8) + offset (4)
constexpr uint32_t kChunkInfoEntryBytes = 8;             // connection id (4) + count (4)
constexpr uint32_t kMinMessageRecordBytes = 8;           // header length + data length
constexpr uint32_t kMaxChunkBytes =
    1u << 30;  // rosbag closes chunks at ~768 KiB; one message may be big

enum Op : uint8_t {
  kOpMessageData = 0x02,
  kOpBagHeader = 0x03,
  kOpIndexData = 0x04,
  kOpChunk = 0x05,
  kOpChunkInfo = 0x06,
  kOpConnection = 0x07,
};

/// Random access to the file with every read checked against its size.
class File {
 public:
  explicit File(const std::filesystem::path& path) : path_(path.string()) {
    std::error_code ec;
    if (!std::filesystem::exists(path, ec)) fail("file not found");
    if (!std::filesystem::is_regular_file(path, ec)) fail("not a regular file");
    size_ = std::filesystem::file_size(path, ec);
    if (ec) fail("cannot read its size: " + ec.message());
    in_.open(path, std::ios::binary);
    if (!in_) fail("cannot open the file");
  }

  uint64_t size() const { return size_; }

  void read(uint64_t pos, void* out, size_t n) {
    if (pos > size_ || n > size_ - pos) {
      fail(fmt::format("truncated: needs {} bytes at byte {} but the file has {} bytes", n, pos,
                       size_));
    }
    in_.seekg(static_cast<std::streamoff>(pos));
    in_.read(static_cast<char*>(out), static_cast<std::streamsize>(n));
    if (!in_) fail(fmt::format("read error at byte {}", pos));
  }

  std::string read_string(uint64_t pos, size_t n) {
    std::string out(n, '\0');
    read(pos, out.data(), n);
    return out;
  }

  uint32_t read_u32(uint64_t pos) {
    uint32_t v;
    read(pos, &v, sizeof v);
    return v;
  }

  [[noreturn]] void fail(const std::string& problem) const {
    throw InputError(fmt::format("bag {}: {}", path_, problem));
  }

 private:
  std::string path_;
  std::ifstream in_;
  uint64_t size_ = 0;
};

/// Fields of a record header ("name=value" entries, each with a 4-byte length prefix).
class Fields {
 public:
  Fields(std::string bytes, uint64_t pos, const File& file) : pos_(pos), file_(file) {
    size_t i = 0;
    while (i < bytes.size()) {
      uint32_t len = 0;
      if (bytes.size() - i < sizeof len) bad("a field length is cut off");
      std::memcpy(&len, bytes.data() + i, sizeof len);
      i += sizeof len;
      if (len > bytes.size() - i)
        bad(fmt::format("a field claims {} bytes, {} are left", len, bytes.size() - i));
      const std::string_view field(bytes.data() + i, len);
      const auto eq = field.find('=');
      if (eq == std::string_view::npos || eq == 0) bad("a field has no 'name='");
      values_[std::string(field.substr(0, eq))] = std::string(field.substr(eq + 1));
      i += len;
    }
  }

  bool has(const std::string& name) const { return values_.count(name) != 0; }

  const std::string& bytes(const std::string& name, size_t size) const {
    const auto it = values_.find(name);
    if (it == values_.end()) bad(fmt::format("field '{}' is missing", name));
    if (size != 0 && it->second.size() != size) {
      bad(fmt::format("field '{}' has {} bytes, expected {}", name, it->second.size(), size));
    }
    return it->second;
  }

  template <typename T>
  T get(const std::string& name) const {
    T v;
    std::memcpy(&v, bytes(name, sizeof(T)).data(), sizeof(T));
    return v;
  }

  [[noreturn]] void bad(const std::string& problem) const {
    file_.fail(fmt::format("corrupt record header at byte {}: {}", pos_, problem));
  }

 private:
  std::map<std::string, std::string> values_;
  uint64_t pos_;
  const File& file_;
};

struct Record {
  uint64_t pos = 0;
  uint8_t op = 0;
  uint64_t data_pos = 0;
  uint32_t data_len = 0;
  uint64_t end = 0;
  std::optional<Fields> fields;
};

/// A decompressed chunk, read like the file (offsets are chunk offsets).
class Memory {
 public:
  Memory(std::vector<uint8_t> bytes, File& file) : bytes_(std::move(bytes)), file_(file) {}

  uint32_t read_u32(uint64_t pos) const {
    uint32_t v;
    std::memcpy(&v, checked(pos, sizeof v), sizeof v);
    return v;
  }
  std::string read_string(uint64_t pos, size_t n) const {
    return std::string(reinterpret_cast<const char*>(checked(pos, n)), n);
  }
  [[noreturn]] void fail(const std::string& problem) const { file_.fail(problem); }
  uint64_t size() const { return bytes_.size(); }

 private:
  const uint8_t* checked(uint64_t pos, size_t n) const {
    if (pos > bytes_.size() || n > bytes_.size() - pos) fail("internal: chunk read out of range");
    return bytes_.data() + pos;
  }

  std::vector<uint8_t> bytes_;
  File& file_;
};

/// Reads the record at `pos` of `src` (the file or a decompressed chunk), which must end at or
/// before `limit`.
template <typename Source>
Record read_record(Source& src, uint64_t pos, uint64_t limit, std::string_view region,
                   const File& file) {
  const auto past = [&](uint64_t end) {
    src.fail(
        fmt::format("truncated or corrupt: the record at offset {} runs to offset {}, past "
                    "the end of the {} (offset {})",
                    pos, end, region, limit));
  };
  if (pos + 4 > limit) past(pos + 4);
  const uint32_t header_len = src.read_u32(pos);
  if (header_len > kMaxRecordHeaderBytes) {
    src.fail(fmt::format("corrupt record at offset {} of the {}: header length {}", pos, region,
                         header_len));
  }
  if (pos + 8 + header_len > limit) past(pos + 8 + header_len);
  Record r;
  r.pos = pos;
  r.fields.emplace(src.read_string(pos + 4, header_len), pos, file);
  r.op = r.fields->get<uint8_t>("op");
  r.data_len = src.read_u32(pos + 4 + header_len);
  r.data_pos = pos + 8 + header_len;
  r.end = r.data_pos + r.data_len;
  if (r.end > limit) past(r.end);
  return r;
}

Record read_record(File& file, uint64_t pos, uint64_t limit, std::string_view region) {
  return read_record(file, pos, limit, region, file);
}

struct ChunkFound {
  std::string compression;
  uint32_t uncompressed_bytes = 0;
  bool verified = false;                ///< records below are known (uncompressed or verified)
  std::map<uint64_t, uint8_t> records;  ///< record offset -> op, when verified
  std::map<uint32_t, uint32_t> counts;  ///< connection -> messages, from its index records
};

/// Walks the records of a chunk's uncompressed data, [begin, end) of `src`.
template <typename Source>
void walk_chunk(Source& src, uint64_t begin, uint64_t end, uint64_t chunk_pos, File& file,
                ChunkFound& found) {
  for (uint64_t pos = begin; pos < end;) {
    const Record r = read_record(src, pos, end, "chunk", file);
    if (r.op != kOpMessageData && r.op != kOpConnection) {
      file.fail(fmt::format("corrupt chunk at byte {}: record op {} inside it", chunk_pos, r.op));
    }
    if (r.op == kOpMessageData) {
      r.fields->get<uint32_t>("conn");
      r.fields->get<uint64_t>("time");
    }
    found.records[pos - begin] = r.op;
    pos = r.end;
  }
}

rosbag::CompressionType compression_type(const std::string& name) {
  return name == "bz2" ? rosbag::compression::BZ2 : rosbag::compression::LZ4;
}

/// Decompresses a chunk with rosbag's own codecs and walks its records.
void walk_compressed_chunk(File& file, const Record& chunk, ChunkFound& found) {
  std::vector<uint8_t> compressed(chunk.data_len);
  file.read(chunk.data_pos, compressed.data(), compressed.size());
  std::vector<uint8_t> data(found.uncompressed_bytes, 0);
  try {
    rosbag::ChunkedFile codec;
    codec.decompress(compression_type(found.compression), data.data(),
                     static_cast<unsigned>(data.size()), compressed.data(),
                     static_cast<unsigned>(compressed.size()));
  } catch (const std::exception& e) {
    file.fail(
        fmt::format("corrupt {} chunk at byte {}: {}", found.compression, chunk.pos, e.what()));
  }
  Memory memory(std::move(data), file);
  walk_chunk(memory, 0, memory.size(), chunk.pos, file, found);
}

ChunkFound read_chunk(File& file, const Record& r, bool verify_compressed) {
  ChunkFound found;
  found.compression = r.fields->bytes("compression", 0);
  found.uncompressed_bytes = r.fields->get<uint32_t>("size");
  if (found.uncompressed_bytes > kMaxChunkBytes) {
    file.fail(fmt::format("corrupt chunk at byte {}: claims {} uncompressed bytes", r.pos,
                          found.uncompressed_bytes));
  }
  if (found.compression == "none") {
    if (found.uncompressed_bytes != r.data_len) {
      file.fail(fmt::format("corrupt chunk at byte {}: size {} but {} bytes of data", r.pos,
                            found.uncompressed_bytes, r.data_len));
    }
    walk_chunk(file, r.data_pos, r.end, r.pos, file, found);
    found.verified = true;
  } else if (found.compression != "lz4" && found.compression != "bz2") {
    file.fail(
        fmt::format("chunk at byte {} has unknown compression '{}'", r.pos, found.compression));
  } else if (verify_compressed) {
    walk_compressed_chunk(file, r, found);
    found.verified = true;
  }
  return found;
}

/// An index offset must lead (past connection records) to a message record of the chunk.
bool points_at_message(const ChunkFound& chunk, uint32_t offset) {
  if (!chunk.verified) {
    return static_cast<uint64_t>(offset) + kMinMessageRecordBytes <= chunk.uncompressed_bytes;
  }
  for (auto it = chunk.records.find(offset); it != chunk.records.end(); ++it) {
    if (it->second == kOpMessageData) return true;
  }
  return false;
}

void read_index_data(File& file, const Record& r, ChunkFound& chunk) {
  const auto& f = *r.fields;
  if (f.get<uint32_t>("ver") != 1)
    file.fail(fmt::format("index record at byte {}: version", r.pos));
  const auto conn = f.get<uint32_t>("conn");
  const auto count = f.get<uint32_t>("count");
  if (static_cast<uint64_t>(count) * kIndexEntryBytes != r.data_len ||
      static_cast<uint64_t>(count) * kMinMessageRecordBytes > chunk.uncompressed_bytes) {
    file.fail(fmt::format("corrupt index record at byte {}: count {} for {} bytes", r.pos, count,
                          r.data_len));
  }
  std::vector<uint8_t> entries(r.data_len);
  file.read(r.data_pos, entries.data(), entries.size());
  for (uint32_t i = 0; i < count; ++i) {
    uint32_t offset;
    std::memcpy(&offset, entries.data() + i * kIndexEntryBytes + 8, sizeof offset);
    if (!points_at_message(chunk, offset)) {
      file.fail(
          fmt::format("corrupt index record at byte {}: entry {} points to chunk offset {}, "
                      "not at a message",
                      r.pos, i, offset));
    }
  }
  if (!chunk.counts.emplace(conn, count).second) {
    file.fail(fmt::format("index record at byte {}: connection {} indexed twice", r.pos, conn));
  }
}

struct BagHeader {
  uint64_t index_pos = 0;
  uint32_t conn_count = 0;
  uint32_t chunk_count = 0;
  uint64_t end = 0;
};

BagHeader read_bag_header(File& file) {
  std::string magic(kMagic.size(), '\0');
  if (file.size() < kMagic.size()) file.fail("not a ROS bag (too short for the #ROSBAG header)");
  file.read(0, magic.data(), magic.size());
  if (magic != kMagic) {
    if (magic.starts_with(kMagicPrefix)) {
      file.fail(fmt::format("unsupported bag version '{}' (only 2.0 is read)",
                            magic.substr(kMagicPrefix.size(), 3)));
    }
    file.fail("not a ROS bag (no '#ROSBAG V2.0' magic at the start)");
  }
  const Record r = read_record(file, kMagic.size(), file.size(), "file");
  if (r.op != kOpBagHeader) file.fail("not a ROS bag (the first record is not a bag header)");
  BagHeader h{r.fields->get<uint64_t>("index_pos"), r.fields->get<uint32_t>("conn_count"),
              r.fields->get<uint32_t>("chunk_count"), r.end};
  if (h.index_pos == 0) {
    file.fail("the bag is not indexed (recording not closed properly?); try 'rosbag reindex'");
  }
  if (h.index_pos < h.end || h.index_pos > file.size() ||
      (h.index_pos == file.size() && (h.conn_count > 0 || h.chunk_count > 0))) {
    file.fail(
        fmt::format("truncated: the index should start at byte {} but the file has {} bytes "
                    "(interrupted copy or recording?)",
                    h.index_pos, file.size()));
  }
  return h;
}

std::map<uint64_t, ChunkFound> walk_data(File& file, const BagHeader& h, bool verify_compressed) {
  std::map<uint64_t, ChunkFound> chunks;
  ChunkFound* current = nullptr;
  for (uint64_t pos = h.end; pos < h.index_pos;) {
    const Record r = read_record(file, pos, h.index_pos, "data section");
    if (r.op == kOpChunk) {
      current = &(chunks[r.pos] = read_chunk(file, r, verify_compressed));
    } else if (r.op == kOpIndexData && current != nullptr) {
      read_index_data(file, r, *current);
    } else if (r.op != kOpConnection) {
      file.fail(fmt::format("corrupt data section: unexpected record op {} at byte {}", r.op, pos));
    }
    pos = r.end;
  }
  return chunks;
}

void check_chunk_info(File& file, const Record& r, const std::map<uint64_t, ChunkFound>& chunks) {
  const auto& f = *r.fields;
  const auto chunk_pos = f.get<uint64_t>("chunk_pos");
  const auto count = f.get<uint32_t>("count");
  f.get<uint64_t>("start_time");
  f.get<uint64_t>("end_time");
  const auto it = chunks.find(chunk_pos);
  if (it == chunks.end()) {
    file.fail(fmt::format("corrupt index: chunk info at byte {} points to byte {}, not a chunk",
                          r.pos, chunk_pos));
  }
  if (static_cast<uint64_t>(count) * kChunkInfoEntryBytes != r.data_len) {
    file.fail(fmt::format("corrupt chunk info at byte {}: count {} for {} bytes", r.pos, count,
                          r.data_len));
  }
  std::vector<uint32_t> pairs(2 * static_cast<size_t>(count));
  file.read(r.data_pos, pairs.data(), r.data_len);
  std::map<uint32_t, uint32_t> counts;
  for (uint32_t i = 0; i < count; ++i) counts[pairs[2 * i]] = pairs[2 * i + 1];
  if (counts != it->second.counts) {
    file.fail(
        fmt::format("corrupt index: the message counts of the chunk at byte {} disagree "
                    "with its index records",
                    chunk_pos));
  }
}

uint32_t check_connection(File& file, const Record& r) {
  const auto conn = r.fields->get<uint32_t>("conn");
  r.fields->bytes("topic", 0);
  if (r.data_len > kMaxConnectionDataBytes) {
    file.fail(fmt::format("corrupt connection record at byte {}: {} bytes", r.pos, r.data_len));
  }
  const Fields header(file.read_string(r.data_pos, r.data_len), r.data_pos, file);
  header.bytes("type", 0);
  header.bytes("md5sum", 0);
  return conn;
}

BagFileSummary walk_index(File& file, const BagHeader& h,
                          const std::map<uint64_t, ChunkFound>& chunks) {
  BagFileSummary summary;
  std::set<uint32_t> connection_ids;
  for (uint64_t pos = h.index_pos; pos < file.size();) {
    const Record r = read_record(file, pos, file.size(), "file");
    if (r.op == kOpConnection) {
      connection_ids.insert(check_connection(file, r));
      ++summary.connections;
    } else if (r.op == kOpChunkInfo) {
      check_chunk_info(file, r, chunks);
      ++summary.chunks;
    } else {
      file.fail(fmt::format("corrupt index: unexpected record op {} at byte {}", r.op, pos));
    }
    pos = r.end;
  }
  if (summary.connections != h.conn_count || summary.chunks != h.chunk_count) {
    file.fail(
        fmt::format("truncated or corrupt index: {} connections and {} chunks, the header "
                    "says {} and {}",
                    summary.connections, summary.chunks, h.conn_count, h.chunk_count));
  }
  for (const auto& [pos, chunk] : chunks) {
    for (const auto& [conn, count] : chunk.counts) {
      if (connection_ids.count(conn) == 0) {
        file.fail(fmt::format("corrupt index: the chunk at byte {} indexes unknown connection {}",
                              pos, conn));
      }
    }
  }
  return summary;
}

}  // namespace

BagFileSummary validate_bag_file(const std::filesystem::path& path, bool verify_compressed_chunks) {
  File file(path);
  const BagHeader header = read_bag_header(file);
  const auto chunks = walk_data(file, header, verify_compressed_chunks);
  BagFileSummary summary = walk_index(file, header, chunks);
  for (const auto& [pos, chunk] : chunks) {
    summary.max_chunk_uncompressed_bytes =
        std::max(summary.max_chunk_uncompressed_bytes, chunk.uncompressed_bytes);
    for (const auto& [conn, count] : chunk.counts) summary.messages += count;
  }
  return summary;
}

}  // namespace qlio::dataset
