#include <gtest/gtest.h>

TEST(Placeholder, BuildsAndLinks) { EXPECT_EQ(1 + 1, 2); }
