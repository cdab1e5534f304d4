// Test helper: a call fails with core::Error of the bad-input kind and the given stable reason.
#pragma once

#include <gtest/gtest.h>

#include "mapfuse/core/error.h"

namespace mapfuse::testing {

/// Runs f(); expects core::Error(kInvalidArgument) with `reason`.
inline void ExpectReason(const auto& f, const char* reason) {
  try {
    f();
    FAIL() << "expected " << reason;
  } catch (const core::Error& e) {
    EXPECT_EQ(e.reason(), reason);
    EXPECT_EQ(e.code(), core::ErrorCode::kInvalidArgument);
  }
}

}  // namespace mapfuse::testing
