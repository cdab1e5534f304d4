// Mesh readers written for hostile input: every count is checked against the bytes before anything
// is allocated, every index against the vertex count, every coordinate for finiteness.
#include "mapfuse/core/mesh.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>

#include "mapfuse/core/error.h"

namespace mapfuse::core {
namespace {

[[noreturn]] void Invalid(const std::string& message) { ThrowInvalid("invalid_mesh", message); }

bool StartsWith(std::string_view s, std::string_view prefix) { return s.substr(0, prefix.size()) == prefix; }

/// Whitespace-separated tokens over a text buffer, line aware.
class TextReader {
 public:
  explicit TextReader(std::string_view text) : text_(text) {}

  [[nodiscard]] bool AtEnd() const { return pos_ >= text_.size(); }

  /// The next line (without the newline); empty view at the end.
  std::string_view NextLine() {
    if (pos_ >= text_.size()) return {};
    const size_t end = std::min(text_.find('\n', pos_), text_.size());
    std::string_view line = text_.substr(pos_, end - pos_);
    pos_ = std::min(end + 1, text_.size());
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    return line;
  }

  /// The next token, skipping whitespace and newlines; empty at the end.
  std::string_view NextToken() {
    while (pos_ < text_.size() && std::isspace(static_cast<unsigned char>(text_[pos_]))) ++pos_;
    const size_t start = pos_;
    while (pos_ < text_.size() && !std::isspace(static_cast<unsigned char>(text_[pos_]))) ++pos_;
    return text_.substr(start, pos_ - start);
  }

  /// Offset of the next unread byte.
  [[nodiscard]] size_t position() const { return pos_; }

 private:
  std::string_view text_;
  size_t pos_ = 0;
};

std::vector<std::string_view> Split(std::string_view line) {
  std::vector<std::string_view> out;
  TextReader reader(line);
  for (std::string_view t = reader.NextToken(); !t.empty(); t = reader.NextToken()) out.push_back(t);
  return out;
}

double ParseDouble(std::string_view token, const char* what) {
  double v = 0.0;
  const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), v);
  if (ec != std::errc() || end != token.data() + token.size()) Invalid(std::string("bad number for ") + what);
  if (!std::isfinite(v)) Invalid(std::string("non-finite ") + what);
  return v;
}

int64_t ParseInt(std::string_view token, const char* what) {
  int64_t v = 0;
  const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), v);
  if (ec != std::errc() || end != token.data() + token.size())
    Invalid(std::string("bad integer for ") + what);
  return v;
}

/// Builds the mesh: vertices as given, polygons fanned from their first vertex, degenerate triangles
/// dropped.
class MeshBuilder {
 public:
  void AddVertex(const Eigen::Vector3d& v) {
    if (!v.allFinite()) Invalid("non-finite vertex coordinate");
    parsed_.mesh.vertices.push_back(v);
  }

  void ReserveVertices(size_t n) { parsed_.mesh.vertices.reserve(n); }

  /// Indices must already be zero-based; checked against the vertices so far (or `vertex_count`).
  void AddPolygon(const std::vector<int64_t>& indices) {
    if (indices.size() < 3) Invalid("face with fewer than 3 vertices");
    const size_t n = parsed_.mesh.vertices.size();
    for (const int64_t i : indices) {
      if (i < 0 || static_cast<uint64_t>(i) >= n)
        Invalid("vertex index " + std::to_string(i) + " out of range");
    }
    ++parsed_.stats.polygons;
    for (size_t k = 1; k + 1 < indices.size(); ++k) {
      AddTriangle({static_cast<uint32_t>(indices[0]), static_cast<uint32_t>(indices[k]),
                   static_cast<uint32_t>(indices[k + 1])});
    }
  }

  ParsedMesh Finish() && {
    if (parsed_.mesh.triangles.empty()) Invalid("mesh has no non-degenerate triangle");
    if (parsed_.mesh.vertices.size() > UINT32_MAX) Invalid("too many vertices");
    return std::move(parsed_);
  }

 private:
  void AddTriangle(const std::array<uint32_t, 3>& t) {
    const auto& v = parsed_.mesh.vertices;
    const Eigen::Vector3d e1 = v[t[1]] - v[t[0]];
    const Eigen::Vector3d e2 = v[t[2]] - v[t[0]];
    const double longest_sq = std::max({e1.squaredNorm(), e2.squaredNorm(), (e2 - e1).squaredNorm()});
    // Zero area, relative to the triangle's own size so that millimetre and metre models agree.
    if (t[0] == t[1] || t[1] == t[2] || t[0] == t[2] || e1.cross(e2).norm() <= 1e-12 * longest_sq) {
      ++parsed_.stats.degenerate_triangles;
      return;
    }
    parsed_.mesh.triangles.push_back(t);
  }

  ParsedMesh parsed_;
};

// ---- STL ----

constexpr size_t kStlHeader = 84;
constexpr size_t kStlFacet = 50;

bool IsBinaryStlSize(std::string_view bytes) {
  if (bytes.size() < kStlHeader) return false;
  uint32_t n = 0;
  std::memcpy(&n, bytes.data() + 80, 4);
  return bytes.size() == kStlHeader + kStlFacet * static_cast<uint64_t>(n);
}

ParsedMesh ReadBinaryStl(std::string_view bytes) {
  uint32_t n = 0;
  std::memcpy(&n, bytes.data() + 80, 4);
  MeshBuilder b;
  b.ReserveVertices(3 * static_cast<size_t>(n));
  for (uint32_t f = 0; f < n; ++f) {
    const char* p = bytes.data() + kStlHeader + kStlFacet * f + 12;  // skip the normal
    for (int k = 0; k < 3; ++k) {
      float xyz[3];
      std::memcpy(xyz, p + 12 * k, 12);
      b.AddVertex(Eigen::Vector3d(xyz[0], xyz[1], xyz[2]));
    }
    b.AddPolygon({3 * int64_t{f}, 3 * int64_t{f} + 1, 3 * int64_t{f} + 2});
  }
  return std::move(b).Finish();
}

ParsedMesh ReadAsciiStl(std::string_view bytes) {
  TextReader r(bytes);
  if (r.NextToken() != "solid") Invalid("ASCII STL must start with 'solid'");
  MeshBuilder b;
  std::vector<int64_t> loop;
  int64_t next_index = 0;
  bool ended = false;
  for (std::string_view t = r.NextToken(); !t.empty(); t = r.NextToken()) {
    if (t == "vertex") {
      Eigen::Vector3d v;
      for (int k = 0; k < 3; ++k) v[k] = ParseDouble(r.NextToken(), "STL vertex");
      b.AddVertex(v);
      loop.push_back(next_index++);
    } else if (t == "endloop") {
      b.AddPolygon(loop);
      loop.clear();
    } else if (t == "endsolid") {
      ended = true;
      break;
    }
    // facet, normal n n n, outer, loop, endfacet and the solid's name: nothing to do.
  }
  if (!loop.empty()) Invalid("unterminated STL facet loop");
  if (!ended) Invalid("ASCII STL without 'endsolid'");
  return std::move(b).Finish();
}

// ---- OBJ ----

ParsedMesh ReadObj(std::string_view bytes) {
  TextReader r(bytes);
  MeshBuilder b;
  std::vector<int64_t> face;
  size_t vertex_count = 0;
  while (!r.AtEnd()) {
    const std::vector<std::string_view> tok = Split(r.NextLine());
    if (tok.empty() || tok[0][0] == '#') continue;
    if (tok[0] == "v") {
      if (tok.size() < 4) Invalid("OBJ vertex needs x y z");
      b.AddVertex({ParseDouble(tok[1], "OBJ vertex"), ParseDouble(tok[2], "OBJ vertex"),
                   ParseDouble(tok[3], "OBJ vertex")});
      ++vertex_count;
    } else if (tok[0] == "f") {
      face.clear();
      for (size_t k = 1; k < tok.size(); ++k) {
        const std::string_view ref = tok[k].substr(0, tok[k].find('/'));  // v, v/vt, v//vn, v/vt/vn
        const int64_t i = ParseInt(ref, "OBJ face index");
        if (i == 0) Invalid("OBJ face index 0 (indices start at 1)");
        // Negative indices count back from the latest vertex: -1 is the last one read.
        face.push_back(i > 0 ? i - 1 : static_cast<int64_t>(vertex_count) + i);
      }
      b.AddPolygon(face);
    }
    // vt, vn, o, g, s, usemtl, mtllib, l, p: not geometry we fuse.
  }
  return std::move(b).Finish();
}

// ---- OFF ----

ParsedMesh ReadOff(std::string_view bytes) {
  TextReader r(bytes);
  const std::string_view magic = r.NextToken();
  if (magic != "OFF") Invalid("OFF must start with 'OFF'");
  // Comments are only allowed before the counts in practice; skip '#' lines there.
  std::string_view t = r.NextToken();
  while (!t.empty() && t[0] == '#') {
    r.NextLine();
    t = r.NextToken();
  }
  const int64_t nv = ParseInt(t, "OFF vertex count");
  const int64_t nf = ParseInt(r.NextToken(), "OFF face count");
  ParseInt(r.NextToken(), "OFF edge count");
  // Each vertex needs at least 6 bytes ("0 0 0\n"), each face at least 8 ("3 0 1 2\n").
  const size_t rest = bytes.size() - r.position();
  if (nv < 0 || nf < 0 || static_cast<uint64_t>(nv) > rest / 6 || static_cast<uint64_t>(nf) > rest / 8) {
    Invalid("OFF counts do not fit the file");
  }
  MeshBuilder b;
  b.ReserveVertices(static_cast<size_t>(nv));
  for (int64_t i = 0; i < nv; ++i) {
    Eigen::Vector3d v;
    for (int k = 0; k < 3; ++k) v[k] = ParseDouble(r.NextToken(), "OFF vertex");
    b.AddVertex(v);
    r.NextLine();  // optional colour
  }
  std::vector<int64_t> face;
  for (int64_t f = 0; f < nf; ++f) {
    const int64_t n = ParseInt(r.NextToken(), "OFF face size");
    if (n < 3 || static_cast<uint64_t>(n) > (bytes.size() - r.position()) / 2) Invalid("bad OFF face size");
    face.clear();
    for (int64_t k = 0; k < n; ++k) face.push_back(ParseInt(r.NextToken(), "OFF face index"));
    b.AddPolygon(face);
    r.NextLine();  // optional colour
  }
  return std::move(b).Finish();
}

// ---- PLY ----

enum class PlyType : uint8_t { kI8, kU8, kI16, kU16, kI32, kU32, kF32, kF64 };

PlyType ParsePlyType(std::string_view name) {
  if (name == "char" || name == "int8") return PlyType::kI8;
  if (name == "uchar" || name == "uint8") return PlyType::kU8;
  if (name == "short" || name == "int16") return PlyType::kI16;
  if (name == "ushort" || name == "uint16") return PlyType::kU16;
  if (name == "int" || name == "int32") return PlyType::kI32;
  if (name == "uint" || name == "uint32") return PlyType::kU32;
  if (name == "float" || name == "float32") return PlyType::kF32;
  if (name == "double" || name == "float64") return PlyType::kF64;
  Invalid("unknown PLY type '" + std::string(name) + "'");
}

size_t PlySize(PlyType t) {
  switch (t) {
    case PlyType::kI8:
    case PlyType::kU8:
      return 1;
    case PlyType::kI16:
    case PlyType::kU16:
      return 2;
    case PlyType::kI32:
    case PlyType::kU32:
    case PlyType::kF32:
      return 4;
    case PlyType::kF64:
      return 8;
  }
  return 0;
}

struct PlyProperty {
  std::string name;
  bool is_list = false;
  PlyType count_type = PlyType::kU8;
  PlyType type = PlyType::kF32;
};

struct PlyElement {
  std::string name;
  uint64_t count = 0;
  std::vector<PlyProperty> properties;
};

/// Reads PLY values from the body: ascii tokens or little-endian binary, bounds checked.
class PlyBody {
 public:
  PlyBody(std::string_view body, bool binary, bool allow_nan = false)
      : body_(body), binary_(binary), allow_nan_(allow_nan), text_(body) {}

  double Read(PlyType t) {
    if (!binary_) {
      const std::string_view token = text_.NextToken();
      // A point cloud's "no return" (PCL writes nan); meshes refuse it.
      if (allow_nan_ && (token == "nan" || token == "-nan" || token == "NaN")) return std::nan("");
      return ParseDouble(token, "PLY value");
    }
    const size_t n = PlySize(t);
    if (body_.size() - pos_ < n) Invalid("PLY body shorter than its header says");
    const char* p = body_.data() + pos_;
    pos_ += n;
    double v = 0.0;
    switch (t) {
      case PlyType::kI8:
        v = Load<int8_t>(p);
        break;
      case PlyType::kU8:
        v = Load<uint8_t>(p);
        break;
      case PlyType::kI16:
        v = Load<int16_t>(p);
        break;
      case PlyType::kU16:
        v = Load<uint16_t>(p);
        break;
      case PlyType::kI32:
        v = Load<int32_t>(p);
        break;
      case PlyType::kU32:
        v = Load<uint32_t>(p);
        break;
      case PlyType::kF32:
        v = Load<float>(p);
        break;
      case PlyType::kF64:
        v = Load<double>(p);
        break;
    }
    return v;
  }

  /// Bytes (binary) or characters (ascii) left: an upper bound on the values still readable.
  [[nodiscard]] size_t Remaining() const {
    return binary_ ? body_.size() - pos_ : body_.size() - text_.position();
  }

 private:
  template <typename T>
  static double Load(const char* p) {
    T v;
    std::memcpy(&v, p, sizeof(T));  // the host is little-endian (x86-64, aarch64)
    return static_cast<double>(v);
  }

  std::string_view body_;
  bool binary_;
  bool allow_nan_;
  TextReader text_;
  size_t pos_ = 0;
};

// A mesh, or with `cloud` the vertices only (faces read and ignored, NaN vertices counted and
// skipped): the point clouds of POST .../scans, which PCL's PLY reader aborted on (cloud_fuzz).
ParsedMesh ReadPly(std::string_view bytes, PlyCloud* cloud = nullptr) {
  const size_t header_end = bytes.find("end_header");
  if (!StartsWith(bytes, "ply") || header_end == std::string_view::npos) Invalid("PLY header missing");
  TextReader header(bytes.substr(0, header_end));
  header.NextLine();  // "ply"
  std::vector<PlyElement> elements;
  std::optional<bool> binary;
  while (!header.AtEnd()) {
    const std::vector<std::string_view> tok = Split(header.NextLine());
    if (tok.empty() || tok[0] == "comment" || tok[0] == "obj_info") continue;
    if (tok[0] == "format") {
      if (tok.size() < 2) Invalid("bad PLY format line");
      if (tok[1] == "ascii")
        binary = false;
      else if (tok[1] == "binary_little_endian")
        binary = true;
      else
        Invalid("unsupported PLY format '" + std::string(tok[1]) + "'");
    } else if (tok[0] == "element") {
      if (tok.size() != 3) Invalid("bad PLY element line");
      const int64_t count = ParseInt(tok[2], "PLY element count");
      if (count < 0) Invalid("negative PLY element count");
      elements.push_back({std::string(tok[1]), static_cast<uint64_t>(count), {}});
    } else if (tok[0] == "property") {
      if (elements.empty()) Invalid("PLY property before any element");
      PlyProperty p;
      if (tok.size() == 5 && tok[1] == "list") {
        p.is_list = true;
        p.count_type = ParsePlyType(tok[2]);
        p.type = ParsePlyType(tok[3]);
        p.name = tok[4];
      } else if (tok.size() == 3) {
        p.type = ParsePlyType(tok[1]);
        p.name = tok[2];
      } else {
        Invalid("bad PLY property line");
      }
      elements.back().properties.push_back(p);
    } else {
      Invalid("unknown PLY header line '" + std::string(tok[0]) + "'");
    }
  }
  if (!binary) Invalid("PLY format line missing");
  size_t body_start = header_end + std::string_view("end_header").size();
  if (body_start < bytes.size() && bytes[body_start] == '\r') ++body_start;
  if (body_start >= bytes.size() || bytes[body_start] != '\n')
    Invalid("PLY end_header not followed by a newline");
  PlyBody body(bytes.substr(body_start + 1), *binary, cloud != nullptr);

  MeshBuilder b;
  bool have_vertices = false;
  bool have_faces = false;
  std::vector<int64_t> face;
  for (const PlyElement& e : elements) {
    // Every row needs at least one byte (binary) or two characters (ascii) per property.
    const size_t min_row = std::max<size_t>(1, e.properties.size()) * (*binary ? 1 : 2);
    if (e.count > body.Remaining() / min_row + 1)
      Invalid("PLY element '" + e.name + "' count does not fit the file");
    const bool is_vertex = e.name == "vertex";
    const bool is_face = e.name == "face" && cloud == nullptr;
    int ix = -1, iy = -1, iz = -1, iface = -1;
    for (int k = 0; k < static_cast<int>(e.properties.size()); ++k) {
      const PlyProperty& p = e.properties[k];
      if (is_vertex && !p.is_list && p.name == "x") ix = k;
      if (is_vertex && !p.is_list && p.name == "y") iy = k;
      if (is_vertex && !p.is_list && p.name == "z") iz = k;
      if (is_face && p.is_list && (p.name == "vertex_indices" || p.name == "vertex_index")) iface = k;
    }
    if (is_vertex) {
      if (ix < 0 || iy < 0 || iz < 0) Invalid("PLY vertex element without x, y, z");
      if (have_vertices) Invalid("PLY file has two vertex elements");
      have_vertices = true;
      if (cloud == nullptr) b.ReserveVertices(e.count);
      else cloud->points.reserve(e.count);
    }
    if (is_face) {
      if (iface < 0) Invalid("PLY face element without a vertex_indices list");
      if (!have_vertices) Invalid("PLY faces before vertices");
      have_faces = true;
    }
    for (uint64_t row = 0; row < e.count; ++row) {
      Eigen::Vector3d v = Eigen::Vector3d::Zero();
      for (int k = 0; k < static_cast<int>(e.properties.size()); ++k) {
        const PlyProperty& p = e.properties[k];
        if (!p.is_list) {
          const double value = body.Read(p.type);
          if (k == ix) v.x() = value;
          if (k == iy) v.y() = value;
          if (k == iz) v.z() = value;
          continue;
        }
        const double n = body.Read(p.count_type);
        if (n < 0 || n != std::floor(n) || n > static_cast<double>(body.Remaining()))
          Invalid("bad PLY list length");
        if (k == iface) face.clear();
        for (int64_t j = 0; j < static_cast<int64_t>(n); ++j) {
          const double value = body.Read(p.type);
          if (k == iface) {
            if (value != std::floor(value)) Invalid("non-integer PLY vertex index");
            // Checked before the cast: a float or ASCII index of 1e30 overflowed int64 (undefined
            // behaviour, reported by UBSan under mesh_fuzz). AddPolygon checks it against the vertices.
            if (!(value >= 0.0 && value <= static_cast<double>(UINT32_MAX))) {
              Invalid("PLY vertex index out of range");
            }
            face.push_back(static_cast<int64_t>(value));
          }
        }
        if (k == iface) b.AddPolygon(face);
      }
      if (is_vertex && cloud != nullptr) {
        if (v.array().isNaN().any()) {
          ++cloud->skipped_nan;  // "no return" in organised clouds
        } else if (!v.allFinite() || v.cwiseAbs().maxCoeff() > 3.0e38) {
          Invalid("non-finite vertex coordinate");
        } else {
          cloud->points.emplace_back(v.cast<float>());
        }
      } else if (is_vertex) {
        b.AddVertex(v);
      }
    }
  }
  if (cloud != nullptr) {
    if (!have_vertices) Invalid("PLY file has no vertex element with x, y, z");
    return {};
  }
  if (!have_faces) Invalid("PLY without faces (a point cloud, not a mesh)");
  return std::move(b).Finish();
}

}  // namespace

PlyCloud ReadPlyCloud(std::string_view bytes) {
  PlyCloud cloud;
  (void)ReadPly(bytes, &cloud);
  return cloud;
}

std::optional<MeshFormat> DetectMeshFormat(std::string_view bytes) {
  if (StartsWith(bytes, "ply")) return MeshFormat::kPly;
  if (StartsWith(bytes, "OFF")) return MeshFormat::kOff;
  // Binary STL headers may also start with "solid"; the size rule decides first.
  if (IsBinaryStlSize(bytes)) return MeshFormat::kStl;
  if (StartsWith(bytes, "solid") && bytes.substr(0, 4096).find("facet") != std::string_view::npos) {
    return MeshFormat::kStl;
  }
  TextReader r(bytes.substr(0, 65536));
  while (!r.AtEnd()) {
    const std::string_view line = r.NextLine();
    if (StartsWith(line, "v ") || StartsWith(line, "f ")) return MeshFormat::kObj;
  }
  return std::nullopt;
}

ParsedMesh ReadMeshWithStats(std::string_view bytes, MeshFormat format) {
  if (bytes.empty()) Invalid("empty mesh file");
  switch (format) {
    case MeshFormat::kStl:
      return IsBinaryStlSize(bytes) ? ReadBinaryStl(bytes) : ReadAsciiStl(bytes);
    case MeshFormat::kObj:
      return ReadObj(bytes);
    case MeshFormat::kOff:
      return ReadOff(bytes);
    case MeshFormat::kPly:
      return ReadPly(bytes);
  }
  Invalid("unknown mesh format");
}

TriangleMesh ReadMesh(std::string_view bytes, MeshFormat format) {
  return std::move(ReadMeshWithStats(bytes, format).mesh);
}

TriangleMesh Transformed(const TriangleMesh& mesh_model, const Eigen::Isometry3d& T_map_model,
                         double scale_to_m) {
  TriangleMesh mesh_map;
  mesh_map.triangles = mesh_model.triangles;
  mesh_map.vertices.reserve(mesh_model.vertices.size());
  for (const Eigen::Vector3d& v : mesh_model.vertices)
    mesh_map.vertices.push_back(T_map_model * (scale_to_m * v));
  return mesh_map;
}

double SurfaceArea(const TriangleMesh& mesh) {
  double area = 0.0;
  for (const auto& t : mesh.triangles) {
    const auto& v = mesh.vertices;
    area += 0.5 * (v[t[1]] - v[t[0]]).cross(v[t[2]] - v[t[0]]).norm();
  }
  return area;
}

namespace {

void CheckSpacing(double spacing_m) {
  if (!(spacing_m > 0.0) || !std::isfinite(spacing_m)) ThrowInvalid("invalid_spacing", "spacing must be > 0");
}

/// Grid subdivisions of triangle t (>= 1), as a double so that absurd meshes cannot overflow.
double Subdivisions(const TriangleMesh& mesh, const std::array<uint32_t, 3>& t, double spacing_m) {
  const Eigen::Vector3d& a = mesh.vertices[t[0]];
  const Eigen::Vector3d u = mesh.vertices[t[1]] - a;
  const Eigen::Vector3d w = mesh.vertices[t[2]] - a;
  const double longest = std::sqrt(std::max({u.squaredNorm(), w.squaredNorm(), (w - u).squaredNorm()}));
  return std::max(1.0, std::ceil(longest / spacing_m));
}

}  // namespace

size_t SampleCount(const TriangleMesh& mesh, double spacing_m) {
  CheckSpacing(spacing_m);
  double count = 0.0;
  for (const auto& t : mesh.triangles) {
    const double n = Subdivisions(mesh, t, spacing_m);
    count += (n + 1) * (n + 2) / 2;
  }
  return count >= static_cast<double>(SIZE_MAX) ? SIZE_MAX : static_cast<size_t>(count);
}

Points3f SampleSurface(const TriangleMesh& mesh, double spacing_m) {
  Points3f samples;
  samples.reserve(SampleCount(mesh, spacing_m));  // once: reserving per triangle would copy quadratically
  for (const auto& t : mesh.triangles) {
    const Eigen::Vector3d& a = mesh.vertices[t[0]];
    const Eigen::Vector3d u = mesh.vertices[t[1]] - a;
    const Eigen::Vector3d w = mesh.vertices[t[2]] - a;
    const auto n = static_cast<int64_t>(Subdivisions(mesh, t, spacing_m));
    for (int64_t i = 0; i <= n; ++i) {
      for (int64_t j = 0; i + j <= n; ++j) {
        // Exact at the vertices and on the edges: a box face's edge samples sit on the box.
        const Eigen::Vector3d p = a + (static_cast<double>(i) / n) * u + (static_cast<double>(j) / n) * w;
        samples.push_back(p.cast<float>());
      }
    }
  }
  return samples;
}

}  // namespace mapfuse::core
