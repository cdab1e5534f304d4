// Shared by the libFuzzer targets (docs/fuzzing.md): what counts as a finding besides the crashes
// and sanitizer reports libFuzzer sees by itself.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string_view>

#include "mapfuse/core/error.h"

namespace mapfuse::fuzz {

/// Reports a broken invariant and aborts, so that libFuzzer saves the input as a crash.
[[noreturn]] inline void Fail(const char* what, std::string_view detail = {}) {
  std::fprintf(stderr, "fuzz invariant broken: %s%s%.*s\n", what, detail.empty() ? "" : ": ",
               static_cast<int>(detail.size()), detail.data());
  std::abort();
}

inline std::string_view AsView(const uint8_t* data, size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

/// Runs a decoder on hostile bytes: a core::Error of a client-side kind (bad input, too large,
/// refused) is the expected answer to garbage; kInternal or kStorage (HTTP 500) and any other
/// exception (std::length_error, std::bad_alloc, cv::Exception...) are findings: the server would
/// answer 500 or die.
template <class F>
void ExpectCleanRejection(F&& decode) {
  try {
    decode();
  } catch (const core::Error& e) {
    if (e.code() == core::ErrorCode::kInternal || e.code() == core::ErrorCode::kStorage) {
      Fail("decoder answered an internal error to bad input", e.what());
    }
  }
}

}  // namespace mapfuse::fuzz
