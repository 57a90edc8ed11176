#include "protocol/messages.hpp"

#include <gtest/gtest.h>

namespace qlio::protocol {
namespace {

TEST(Messages, TypeOfNamesEveryBody) {
  EXPECT_EQ(type_of(Body{PoseRequest{}}), MessageType::kPoseRequest);
  EXPECT_EQ(type_of(Body{Measurements{}}), MessageType::kMeasurements);
  EXPECT_EQ(type_of(Body{ScanData{}}), MessageType::kScanData);
  EXPECT_EQ(to_string(MessageType::kStateUpdate), "STATE_UPDATE");
  EXPECT_EQ(to_string(ScanCodec::kDraco), "draco");
}

}  // namespace
}  // namespace qlio::protocol
