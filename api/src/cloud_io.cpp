#include "cloud_io.h"

#include <pcl/io/lzf.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <sstream>

#include "mapfuse/core/error.h"
#include "mapfuse/core/mesh.h"

namespace mapfuse::api {
namespace {

[[noreturn]] void Unreadable(const std::string& why) { core::ThrowInvalid("invalid_cloud", why); }

constexpr uint64_t kMaxFilePoints = 100'000'000;
// One point's fields (SIZE x COUNT summed over FIELDS); PCL's own readers stop far below. Keeps
// points x point size (the bytes the header announces) from overflowing 64 bits.
constexpr uint64_t kMaxPointBytes = 1 << 16;

std::vector<std::string> Words(const std::string& line) {
  std::vector<std::string> out;
  std::istringstream in(line);
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

uint64_t Count(const std::string& text, const char* what) {
  char* end = nullptr;
  errno = 0;
  const unsigned long long v = std::strtoull(text.c_str(), &end, 10);
  if (text.empty() || *end != '\0' || errno != 0 || v > kMaxFilePoints)
    Unreadable(std::string("bad ") + what);
  return v;
}

// A PCD file read by us, not by PCL: PCL 1.13's PCDReader trusts its header (a body shorter than
// announced, mismatched ASCII lines, and, found by cloud_fuzz, a valid-looking binary file that
// made it allocate ~100 TB). The header is parsed strictly, the body is checked against it, and x, y,
// z are taken out with every offset bounded. binary_compressed bodies are LZF-decompressed with
// PCL's lzfDecompress (bounded by the output size the header implies).
struct PcdField {
  std::string name;
  uint64_t size = 0;
  char type = 'F';
  uint64_t count = 1;
  uint64_t offset = 0;  ///< within a point (binary, ascii: index of its first value)
};

double ValueAt(const uint8_t* p, const PcdField& f) {
  if (f.type == 'F') {
    if (f.size == 4) {
      float v;
      std::memcpy(&v, p, 4);
      return v;
    }
    double v;
    std::memcpy(&v, p, 8);
    return v;
  }
  uint64_t bits = 0;
  std::memcpy(&bits, p, f.size);  // little-endian
  if (f.type == 'U') return static_cast<double>(bits);
  const int shift = static_cast<int>(64 - 8 * f.size);
  return static_cast<double>(static_cast<int64_t>(bits << shift) >> shift);
}

void AddPoint(const double v[3], LoadedCloud& out) {
  if (std::isnan(v[0]) || std::isnan(v[1]) || std::isnan(v[2])) {
    ++out.skipped_nan;
    return;
  }
  for (int a = 0; a < 3; ++a) {
    if (!std::isfinite(v[a]) || std::abs(v[a]) > 3.0e38) {
      core::ThrowInvalid("invalid_points", "point cloud has infinite coordinates");
    }
  }
  out.points.emplace_back(static_cast<float>(v[0]), static_cast<float>(v[1]), static_cast<float>(v[2]));
}

LoadedCloud ReadPcd(const std::string& bytes) {
  size_t pos = 0;
  std::vector<std::string> fields, sizes, types, counts;
  uint64_t width = 0, height = 1, points = 0;
  bool has_points = false;
  std::string data;
  while (pos < bytes.size() && data.empty()) {
    size_t eol = bytes.find('\n', pos);
    if (eol == std::string::npos) Unreadable("PCD header has no DATA line");
    const std::string line = bytes.substr(pos, eol - pos);
    pos = eol + 1;
    const auto w = Words(line);
    if (w.empty() || w[0][0] == '#') continue;
    const std::vector<std::string> rest(w.begin() + 1, w.end());
    auto once = [&](std::vector<std::string>& into) {
      if (!into.empty()) Unreadable("PCD header has two " + w[0] + " lines");
      if (rest.empty()) Unreadable("PCD header line " + w[0] + " is empty");
      into = rest;
    };
    if (w[0] == "FIELDS")
      once(fields);
    else if (w[0] == "SIZE")
      once(sizes);
    else if (w[0] == "TYPE")
      once(types);
    else if (w[0] == "COUNT")
      once(counts);
    else if (w[0] == "WIDTH" && rest.size() == 1)
      width = Count(rest[0], "WIDTH");
    else if (w[0] == "HEIGHT" && rest.size() == 1)
      height = Count(rest[0], "HEIGHT");
    else if (w[0] == "POINTS" && rest.size() == 1) {
      points = Count(rest[0], "POINTS");
      has_points = true;
    } else if (w[0] == "DATA" && rest.size() == 1)
      data = rest[0];
    else if (w[0] != "VERSION" && w[0] != "VIEWPOINT")
      Unreadable("unknown PCD header line '" + w[0] + "'");
  }
  if (fields.empty() || sizes.size() != fields.size() || types.size() != fields.size() ||
      (!counts.empty() && counts.size() != fields.size())) {
    Unreadable("PCD header FIELDS, SIZE, TYPE and COUNT do not match");
  }
  if (width > kMaxFilePoints || height > kMaxFilePoints || width * height > kMaxFilePoints)
    Unreadable("PCD WIDTH x HEIGHT is too large");
  if (!has_points) points = width * height;
  if (points != width * height) Unreadable("PCD POINTS is not WIDTH x HEIGHT");
  std::vector<PcdField> layout(fields.size());
  uint64_t point_size = 0, values = 0;
  const PcdField* axis[3] = {nullptr, nullptr, nullptr};
  for (size_t i = 0; i < fields.size(); ++i) {
    PcdField& f = layout[i];
    f.name = fields[i];
    f.size = Count(sizes[i], "SIZE");
    f.count = counts.empty() ? 1 : Count(counts[i], "COUNT");
    f.type = types[i].size() == 1 ? types[i][0] : '?';
    // TYPE F of SIZE 1 or 2 made PCL's binary reader allocate ~100 TB (cloud_fuzz): floats are 4 or 8.
    if ((f.size != 1 && f.size != 2 && f.size != 4 && f.size != 8) ||
        (f.type != 'F' && f.type != 'I' && f.type != 'U') || (f.type == 'F' && f.size != 4 && f.size != 8) ||
        f.count == 0 || f.count > 4096) {
      Unreadable("bad PCD field " + f.name);
    }
    f.offset = point_size;
    point_size += f.size * f.count;
    values += f.count;
    if (point_size > kMaxPointBytes)
      Unreadable("PCD points are larger than " + std::to_string(kMaxPointBytes) + " bytes");
    const int a = f.name == "x" ? 0 : f.name == "y" ? 1 : f.name == "z" ? 2 : -1;
    if (a >= 0) {
      if (axis[a] != nullptr) Unreadable("PCD file has two " + f.name + " fields");
      axis[a] = &f;
    }
  }
  if (!axis[0] || !axis[1] || !axis[2]) Unreadable("PCD file has no x, y, z fields");
  LoadedCloud out;
  if (points == 0) return out;
  const uint64_t remaining = bytes.size() - pos;
  const auto* body = reinterpret_cast<const uint8_t*>(bytes.data() + pos);
  if (data == "binary") {
    if (remaining < points * point_size) Unreadable("PCD binary data is shorter than its header says");
    out.points.reserve(points);
    for (uint64_t i = 0; i < points; ++i) {
      const uint8_t* point = body + i * point_size;
      double v[3];
      for (int a = 0; a < 3; ++a) v[a] = ValueAt(point + axis[a]->offset, *axis[a]);
      AddPoint(v, out);
    }
  } else if (data == "binary_compressed") {
    // [uint32 compressed size][uint32 uncompressed size][LZF]; decompressed, the fields lie one after
    // the other, each for all points (structure of arrays).
    if (remaining < 8) Unreadable("PCD compressed data is truncated");
    uint32_t compressed = 0, uncompressed = 0;
    std::memcpy(&compressed, body, 4);
    std::memcpy(&uncompressed, body + 4, 4);
    if (remaining - 8 < compressed || uncompressed != points * point_size) {
      Unreadable("PCD compressed data does not match its header");
    }
    std::vector<uint8_t> raw(uncompressed);
    errno = 0;
    if (pcl::lzfDecompress(body + 8, compressed, raw.data(), uncompressed) != uncompressed) {
      Unreadable("PCD compressed data is corrupt");
    }
    out.points.reserve(points);
    for (uint64_t i = 0; i < points; ++i) {
      double v[3];
      for (int a = 0; a < 3; ++a) {
        const PcdField& f = *axis[a];
        v[a] = ValueAt(raw.data() + f.offset * points + i * f.size * f.count, f);
      }
      AddPoint(v, out);
    }
  } else if (data == "ascii") {
    // Each point is one line of exactly the values the header announces (PCL read mismatched lines
    // leniently; when all mismatched its conversion indexed an empty cloud: cloud_fuzz).
    uint64_t index[3];
    for (int a = 0; a < 3; ++a) {
      index[a] = 0;
      for (const auto& f : layout) {
        if (&f == axis[a]) break;
        index[a] += f.count;
      }
    }
    out.points.reserve(points);
    uint64_t lines = 0;
    for (size_t at = pos; at < bytes.size();) {
      size_t eol = bytes.find('\n', at);
      if (eol == std::string::npos) eol = bytes.size();
      const auto w = Words(bytes.substr(at, eol - at));
      at = eol + 1;
      if (w.empty()) continue;
      if (++lines > points) Unreadable("PCD data holds more points than its header announces");
      if (w.size() != values) {
        Unreadable("PCD line " + std::to_string(lines) + " holds " + std::to_string(w.size()) +
                   " values, the header announces " + std::to_string(values));
      }
      double v[3];
      for (int a = 0; a < 3; ++a) {
        const std::string& text = w[index[a]];
        char* end = nullptr;
        v[a] = std::strtod(text.c_str(), &end);
        if (end == text.c_str() || *end != '\0') Unreadable("PCD line " + std::to_string(lines) + ": bad number");
      }
      AddPoint(v, out);
    }
    if (lines != points) {
      Unreadable("PCD data holds " + std::to_string(lines) + " points, the header announces " +
                 std::to_string(points));
    }
  } else {
    Unreadable("PCD DATA must be ascii, binary or binary_compressed");
  }
  return out;
}

}  // namespace

LoadedCloud ReadCloud(const std::string& bytes, CloudFormat format) {
  if (bytes.empty()) core::ThrowInvalid("invalid_cloud", "empty point cloud file");
  if (format == CloudFormat::kPcd) return ReadPcd(bytes);
  // PLY through core's strict reader (the one meshes use, fuzzed by mesh_fuzz): PCL's PLY reader
  // aborted the process on an empty obj_info line (an assert inside libpcl_io; cloud_fuzz).
  core::PlyCloud cloud;
  try {
    cloud = core::ReadPlyCloud(bytes);
  } catch (const core::Error& e) {
    core::ThrowInvalid("invalid_cloud", e.what());
  }
  LoadedCloud out;
  out.points = std::move(cloud.points);
  out.skipped_nan = cloud.skipped_nan;
  return out;
}

std::string WritePcd(const core::Points3f& points) {
  std::string out =
      "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n"
      "COUNT 1 1 1\nWIDTH " +
      std::to_string(points.size()) + "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS " +
      std::to_string(points.size()) + "\nDATA binary\n";
  const size_t header = out.size();
  out.resize(header + points.size() * 12);
  char* dst = out.data() + header;
  for (const auto& p : points) {
    std::memcpy(dst, p.data(), 12);
    dst += 12;
  }
  return out;
}

}  // namespace mapfuse::api
