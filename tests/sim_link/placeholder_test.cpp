#include <gtest/gtest.h>
// Replaced by the link model tests.
