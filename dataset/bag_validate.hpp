#pragma once
// Private header: a structural check of a ROS bag 2.0 file, run before rosbag_storage opens it.
// rosbag_storage trusts the lengths and offsets in a bag and can read out of bounds (or crash) on
// a truncated or corrupted file; this check walks every record header so that what rosbag reads
// afterwards lies inside the file and inside its chunk.

#include <cstdint>
#include <filesystem>

namespace qlio::dataset {

struct BagFileSummary {
  uint32_t connections = 0;
  uint32_t chunks = 0;
  uint64_t messages = 0;                      ///< messages listed in the index
  uint32_t max_chunk_uncompressed_bytes = 0;  ///< an upper bound for any one message [bytes]
};

/// Checks the file: the "#ROSBAG V2.0" magic, the bag header (index position inside the file),
/// every record's extent, the chunk headers, the index records (offsets inside their chunk; for
/// uncompressed chunks, at a message record, whose headers are checked too) and the connection and
/// chunk-info records of the index. Compressed chunks are checked inside only with
/// `verify_compressed_chunks` (it decompresses each once more); otherwise their contents are left
/// to the codec's checksum and index offsets into them are only range-checked.
/// Throws common::InputError naming the file, the byte position and the problem.
BagFileSummary validate_bag_file(const std::filesystem::path& path, bool verify_compressed_chunks);

}  // namespace qlio::dataset
