// Private: the little-endian raw values and LEB128 varints of the record codecs (recorded_scan.cpp,
// relative_scan.cpp). `fail(const char* what)` must throw: each codec names its own corruption.
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <string_view>

namespace mapfuse::core::codec {

inline void PutVarint(std::string& out, uint64_t v) {
  while (v >= 0x80) {
    out.push_back(static_cast<char>((v & 0x7F) | 0x80));
    v >>= 7;
  }
  out.push_back(static_cast<char>(v));
}

template <class Fail>
uint64_t GetVarint(std::string_view in, size_t& pos, Fail&& fail) {
  uint64_t v = 0;
  for (int shift = 0; shift < 64; shift += 7) {
    if (pos >= in.size()) fail("truncated varint");
    const auto byte = static_cast<uint8_t>(in[pos++]);
    v |= uint64_t{byte & 0x7Fu} << shift;
    if ((byte & 0x80) == 0) return v;
  }
  fail("varint too long");
  return 0;  // not reached: fail throws
}

template <class T>
void PutRaw(std::string& out, T v) {
  char bytes[sizeof(T)];
  std::memcpy(bytes, &v, sizeof(T));  // little-endian hosts only (x86-64, arm64), as the diff codec
  out.append(bytes, sizeof(T));
}

template <class T, class Fail>
T GetRaw(std::string_view in, size_t& pos, Fail&& fail) {
  if (in.size() - pos < sizeof(T)) fail("truncated header");
  T v;
  std::memcpy(&v, in.data() + pos, sizeof(T));
  pos += sizeof(T);
  return v;
}

}  // namespace mapfuse::core::codec
