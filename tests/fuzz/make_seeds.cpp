// Writes the generated seed corpora of the fuzz targets (tests/fuzz/run.sh calls it; docs/fuzzing.md):
// valid inputs made by the code's own encoders, small samples of the real datasets in
// ../shared/data (so that nothing large enters the repository), and the hostile files of issue 9
// (NaN / 17-level / 100 000-level OctoMap trees, truncations, bit flips, huge counts).
//
//   make_seeds OUT_DIR [DATA_DIR]   writes OUT_DIR/<target>/<seed>; DATA_DIR may be missing.
#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>
#include <zstd.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "api_routes.h"
#include "cloud_io.h"
#include "mapfuse/core/change_set.h"
#include "mapfuse/core/mesh.h"
#include "mapfuse/core/occupancy_map.h"
#include "mapfuse/core/relative_scan.h"
#include "mapfuse/storage/store.h"

namespace fs = std::filesystem;
using namespace mapfuse;

namespace {

fs::path g_out;

void Write(const std::string& target, const std::string& name, const std::string& bytes) {
  const fs::path dir = g_out / target;
  fs::create_directories(dir);
  std::ofstream(dir / name, std::ios::binary) << bytes;
}

std::string ReadFile(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

std::string Selector(uint8_t selector, const std::string& bytes) {
  return std::string(1, static_cast<char>(selector)) + bytes;
}

template <class T>
void Put(std::string& out, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  out.append(b, sizeof(T));
}

// A few walls seen from two origins: maps with free and occupied leaves at several depths.
core::OccupancyMap RoomMap(double resolution, std::vector<core::RecordedScan>* records = nullptr,
                           std::vector<core::ChangeSet>* versions = nullptr) {
  core::OccupancyMap::Options options;
  options.resolution_m = resolution;
  core::OccupancyMap map(options);
  for (int shot = 0; shot < 2; ++shot) {
    core::Points3f points;
    for (int i = 0; i < 12; ++i) {
      for (int j = 0; j < 6; ++j) {
        points.emplace_back(1.0f + 0.5f * shot, -0.6f + 0.1f * i, 0.1f * j);
        points.emplace_back(-0.6f + 0.1f * i, 1.2f, 0.1f * j + 0.05f * shot);
      }
    }
    core::RecordedScan record;
    core::ChangeSet changes =
        map.InsertPointCloud(points, Eigen::Vector3f(0.0f, 0.1f * shot, 0.3f), 3.0, &record);
    if (records) records->push_back(record);
    if (versions) versions->push_back(std::move(changes));
  }
  return map;
}

// ---- octomap ----

std::string Bt(const core::OccupancyMap& map) {
  std::ostringstream s;
  map.WriteBinary(s);
  return s.str();
}
std::string Ot(const core::OccupancyMap& map) {
  std::ostringstream s;
  map.WriteFull(s);
  return s.str();
}

// Selector of octomap_fuzz: bit 0 .bt, bits 1-2 the resolution index (0.1, 0.08, 0.05, 0.2).
constexpr uint8_t kRes01 = 0 << 1, kRes008 = 1 << 1;

std::string OctomapHeader(bool binary, const std::string& size, const std::string& res) {
  return std::string(binary ? "# Octomap OcTree binary file\n" : "# Octomap OcTree file\n") +
         "id OcTree\nsize " + size + "\nres " + res + "\ndata\n";
}

void OctomapSeeds(const fs::path& data) {
  const core::OccupancyMap map = RoomMap(0.1);
  const std::string bt = Bt(map), ot = Ot(map);
  Write("octomap", "room.bt", Selector(kRes01 | 1, bt));
  Write("octomap", "room.ot", Selector(kRes01, ot));
  const core::OccupancyMap empty(core::OccupancyMap::Options{0.1, {}});
  Write("octomap", "empty.bt", Selector(kRes01 | 1, Bt(empty)));
  Write("octomap", "empty.ot", Selector(kRes01, Ot(empty)));
  // Issue 9: truncated files (half of it; 3 bytes of data), one flipped bit in the data.
  Write("octomap", "truncated-half.ot", Selector(kRes01, ot.substr(0, ot.size() / 2)));
  Write("octomap", "truncated-half.bt", Selector(kRes01 | 1, bt.substr(0, bt.size() / 2)));
  const size_t data_at = ot.find("data\n") + 5;
  Write("octomap", "truncated-3.ot", Selector(kRes01, ot.substr(0, data_at + 3)));
  Write("octomap", "truncated-3.bt", Selector(kRes01 | 1, bt.substr(0, bt.find("data\n") + 5 + 3)));
  for (size_t at : {data_at + 2, data_at + 4, ot.size() - 1}) {
    std::string flipped = ot;
    flipped[at] = static_cast<char>(flipped[at] ^ 0x40);
    Write("octomap", "bitflip-" + std::to_string(at) + ".ot", Selector(kRes01, flipped));
  }
  // A NaN and an infinite log-odds in the root's value (the first 4 bytes of .ot data).
  for (const float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
    std::string file = ot;
    std::memcpy(file.data() + data_at, &bad, 4);
    Write("octomap", std::isnan(bad) ? "nan-root.ot" : "inf-root.ot", Selector(kRes01, file));
  }
  // A leaf with NaN: a root with one child leaf.
  {
    std::string file = OctomapHeader(false, "2", "0.1");
    Put(file, 0.0f);
    file.push_back(1);
    Put(file, std::numeric_limits<float>::quiet_NaN());
    file.push_back(0);
    Write("octomap", "nan-leaf.ot", Selector(kRes01, file));
  }
  // Trees deeper than 16 levels: 17 levels, and 100 000 nested inner nodes (stack depth).
  for (const int depth : {17, 100000}) {
    std::string bt_file = OctomapHeader(true, std::to_string(depth + 1), "0.1");
    for (int i = 0; i < depth; ++i) bt_file.append("\x03\x00", 2);  // child 0 is an inner node
    bt_file.append("\x02\x00", 2);                                  // its child 0 an occupied leaf
    Write("octomap", "deep-" + std::to_string(depth) + ".bt", Selector(kRes01 | 1, bt_file));
    std::string ot_file = OctomapHeader(false, std::to_string(depth + 1), "0.1");
    for (int i = 0; i < depth; ++i) {
      Put(ot_file, 0.5f);
      ot_file.push_back(1);  // one child
    }
    Put(ot_file, 2.0f);
    ot_file.push_back(0);
    Write("octomap", "deep-" + std::to_string(depth) + ".ot", Selector(kRes01, ot_file));
  }
  // Huge or lying sizes.
  Write("octomap", "huge-size.bt",
        Selector(kRes01 | 1, OctomapHeader(true, "18446744073709551615", "0.1") + "\x02\x00"));
  Write("octomap", "huge-size.ot",
        Selector(kRes01, OctomapHeader(false, "4294967295", "0.1") + std::string(5, '\0')));
  Write("octomap", "negative-res.ot",
        Selector(kRes01, OctomapHeader(false, "1", "-0.1") + std::string(5, '\0')));
  Write("octomap", "nan-res.bt", Selector(kRes01 | 1, OctomapHeader(true, "1", "nan") + "\x02\x00"));
  Write("octomap", "trailing.bt", Selector(kRes01 | 1, bt + "trailing garbage"));
  // The real map (208 KB, 0.08 m), when the datasets are there.
  const fs::path geb = data / "octomap-samples" / "geb079.bt";
  if (fs::exists(geb)) Write("octomap", "geb079.bt", Selector(kRes008 | 1, ReadFile(geb)));
}

// ---- change sets, recorded scans, stored blobs ----

void CodecSeeds() {
  std::vector<core::RecordedScan> records;
  std::vector<core::ChangeSet> versions;
  const core::OccupancyMap map = RoomMap(0.1, &records, &versions);
  const std::string snapshot = core::Encode(map.Snapshot());
  Write("change_set", "snapshot", snapshot);
  Write("change_set", "empty", core::Encode({}));
  for (size_t v = 0; v < versions.size(); ++v)
    Write("change_set", "version-" + std::to_string(v + 1), core::Encode(versions[v]));
  Write("change_set", "truncated", snapshot.substr(0, snapshot.size() / 2));
  std::string huge_count = snapshot;
  std::memset(huge_count.data() + 4, 0xFF, 8);
  Write("change_set", "huge-count", huge_count);

  for (size_t i = 0; i < records.size(); ++i)
    Write("recorded_scan", "scan-" + std::to_string(i), core::EncodeRecordedScan(records[i]));
  core::RecordedScan unlimited = records[0];
  unlimited.max_range_m = -1.0;
  Write("recorded_scan", "unlimited", core::EncodeRecordedScan(unlimited));
  Write("recorded_scan", "empty", core::EncodeRecordedScan({}));
  // Relative records of streamed frames (docs/refusion.md): a small laser-like fan and an empty one.
  {
    core::Points3f fan;
    for (int b = 0; b < 12; ++b) fan.emplace_back(2.0f * std::cos(0.2f * b), 2.0f * std::sin(0.2f * b), 0.0f);
    core::Pose3 mount = core::Pose3::Identity();
    mount.translation() = Eigen::Vector3d(0.1, 0.0, 0.3);
    Write("recorded_scan", "relative-fan", core::EncodeRelativeScan(core::MakeRelativeScan(fan, mount, 8.0, {0.05, 0.001})));
    Write("recorded_scan", "relative-empty", core::EncodeRelativeScan(core::MakeRelativeScan({}, mount, -1.0, {0.0, 0.001})));
  }

  Write("stored_blob", "snapshot", Selector(0, storage::Store::Compress(snapshot)));
  Write("stored_blob", "version", Selector(0, storage::Store::Compress(core::Encode(versions[0]))));
  Write("stored_blob", "scan", Selector(1, storage::Store::Compress(core::EncodeRecordedScan(records[0]))));
  // A frame that declares 3 GB of zeros in a few bytes, and one without a declared size.
  std::string zeros(1 << 20, '\0');
  std::string frame(ZSTD_compressBound(zeros.size()), '\0');
  frame.resize(ZSTD_compress(frame.data(), frame.size(), zeros.data(), zeros.size(), 19));
  Write("stored_blob", "zeros-1MiB", Selector(0, frame));
  Write("stored_blob", "truncated", Selector(0, frame.substr(0, frame.size() / 2)));
  ZSTD_CCtx* cctx = ZSTD_createCCtx();
  ZSTD_CCtx_setParameter(cctx, ZSTD_c_contentSizeFlag, 0);
  std::string unsized(ZSTD_compressBound(snapshot.size()), '\0');
  unsized.resize(ZSTD_compress2(cctx, unsized.data(), unsized.size(), snapshot.data(), snapshot.size()));
  ZSTD_freeCCtx(cctx);
  Write("stored_blob", "unsized", Selector(0, unsized));
}

// ---- meshes ----

std::string BinaryStl(const core::TriangleMesh& mesh) {
  std::string out(80, ' ');
  out.replace(0, 5, "solid");  // a binary STL whose header starts like an ASCII one
  Put(out, static_cast<uint32_t>(mesh.triangles.size()));
  for (const auto& t : mesh.triangles) {
    for (int k = 0; k < 3; ++k) Put(out, 0.0f);
    for (uint32_t i : t) {
      for (int k = 0; k < 3; ++k) Put(out, static_cast<float>(mesh.vertices[i][k]));
    }
    Put(out, uint16_t{0});
  }
  return out;
}

std::string AsciiStl(const core::TriangleMesh& mesh) {
  std::ostringstream s;
  s << "solid cube\n";
  for (const auto& t : mesh.triangles) {
    s << " facet normal 0 0 0\n  outer loop\n";
    for (uint32_t i : t)
      s << "   vertex " << mesh.vertices[i].x() << ' ' << mesh.vertices[i].y() << ' ' << mesh.vertices[i].z()
        << '\n';
    s << "  endloop\n endfacet\n";
  }
  s << "endsolid cube\n";
  return s.str();
}

std::string Obj(const core::TriangleMesh& mesh) {
  std::ostringstream s;
  s << "# cube\no cube\n";
  for (const auto& v : mesh.vertices) s << "v " << v.x() << ' ' << v.y() << ' ' << v.z() << '\n';
  s << "vn 0 0 1\n";
  for (size_t f = 0; f < mesh.triangles.size(); ++f) {
    const auto& t = mesh.triangles[f];
    if (f % 2) {
      s << "f " << t[0] + 1 << "//1 " << t[1] + 1 << "//1 " << t[2] + 1 << "//1\n";
    } else {
      const long n = static_cast<long>(mesh.vertices.size());
      s << "f " << static_cast<long>(t[0]) - n << ' ' << static_cast<long>(t[1]) - n << ' '
        << static_cast<long>(t[2]) - n << '\n';
    }
  }
  return s.str();
}

std::string BinaryPly(const core::TriangleMesh& mesh) {
  std::string out = "ply\nformat binary_little_endian 1.0\ncomment fuzz seed\nelement vertex " +
                    std::to_string(mesh.vertices.size()) +
                    "\nproperty float x\nproperty float y\nproperty float z\nelement face " +
                    std::to_string(mesh.triangles.size()) +
                    "\nproperty list uchar int vertex_indices\nend_header\n";
  for (const auto& v : mesh.vertices) {
    for (int k = 0; k < 3; ++k) Put(out, static_cast<float>(v[k]));
  }
  for (const auto& t : mesh.triangles) {
    out.push_back(3);
    for (uint32_t i : t) Put(out, static_cast<int32_t>(i));
  }
  return out;
}

// Selector of mesh_fuzz: bits 0-1 the format (MeshFormat order), bit 2 detect.
constexpr uint8_t kStl = 0, kObj = 1, kOff = 2, kPly = 3, kDetect = 4;

void MeshSeeds(const fs::path& data) {
  const std::string off =
      "OFF\n# a unit cube\n8 12 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
      "3 0 2 1\n3 0 3 2\n3 4 5 6\n3 4 6 7\n3 0 1 5\n3 0 5 4\n3 2 3 7\n3 2 7 6\n3 1 2 6\n3 1 6 5\n3 0 4 7\n3 "
      "0 7 3\n";
  const core::TriangleMesh cube = core::ReadMesh(off, core::MeshFormat::kOff);
  Write("mesh", "cube.off", Selector(kOff, off));
  Write("mesh", "cube-binary.stl", Selector(kStl, BinaryStl(cube)));
  Write("mesh", "cube-ascii.stl", Selector(kStl | kDetect, AsciiStl(cube)));
  Write("mesh", "cube.obj", Selector(kObj | kDetect, Obj(cube)));
  Write("mesh", "cube-binary.ply", Selector(kPly, BinaryPly(cube)));
  Write("mesh", "quad.off", Selector(kOff | kDetect, "OFF\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n"));
  Write(
      "mesh", "cube-ascii.ply",
      Selector(
          kPly,
          "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n"
          "property uchar red\nelement face 2\nproperty list uchar uint vertex_index\nend_header\n"
          "0 0 0 255\n1 0 0 0\n1 1 0 0\n0 1 1 7\n3 0 1 2\n4 0 1 2 3\n"));
  std::string huge = BinaryStl(cube);
  Write("mesh", "stl-huge-count.stl",
        Selector(kStl, huge.substr(0, 80) + std::string("\xff\xff\xff\x7f", 4) + huge.substr(84)));
  Write("mesh", "off-huge-counts.off", Selector(kOff, "OFF\n99999999999 99999999999 0\n0 0 0\n"));
  for (const char* name : {"cube_cgal.off", "cube_quad_cgal.off", "cube_pcl.ply"}) {
    const fs::path file = data / "meshes-box" / name;
    if (!fs::exists(file)) continue;
    const bool ply = std::string(name).ends_with(".ply");
    Write("mesh", name, Selector(ply ? kPly : kOff, ReadFile(file)));
  }
}

// ---- clouds ----

// Selector of cloud_fuzz: bit 0 PLY.
void CloudSeeds(const fs::path& data) {
  core::Points3f points;
  for (int i = 0; i < 40; ++i) points.emplace_back(0.1f * i, 0.05f * (i % 7), 1.0f + 0.01f * i);
  Write("cloud", "binary.pcd", Selector(0, api::WritePcd(points)));
  std::ostringstream ascii;
  ascii << "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 "
           "1\nWIDTH 5\nHEIGHT 1\n"
           "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 5\nDATA ascii\n";
  for (int i = 0; i < 4; ++i) ascii << 0.5 * i << ' ' << 1 - 0.25 * i << " 2 " << i << '\n';
  ascii << "nan nan nan 0\n";
  Write("cloud", "ascii.pcd", Selector(0, ascii.str()));
  Write("cloud", "organized-binary.pcd",
        Selector(
            0,
            std::string(
                "VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 2\n"
                "POINTS 4\nDATA binary\n") +
                std::string(64, '\x01')));
  std::string ply =
      "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty "
      "float z\nend_header\n";
  for (int i = 0; i < 9; ++i) Put(ply, 0.5f * i);
  Write("cloud", "binary.ply", Selector(1, ply));
  Write("cloud", "ascii.ply",
        Selector(1,
                 "ply\nformat ascii 1.0\ncomment x\nelement vertex 3\nproperty double x\nproperty double "
                 "y\nproperty double z\n"
                 "property uchar red\nend_header\n0 0 1 3\n1 0 1 4\n0 1 1 5\n"));
  Write("cloud", "big-endian.ply",
        Selector(1,
                 "ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float "
                 "y\nproperty float z\n"
                 "end_header\n" +
                     std::string(12, '\x3f')));
  // A small binary_compressed sample of the real office scan (PCL's LZF coder).
  const fs::path office = data / "pcl-office" / "office1.pcd";
  pcl::PointCloud<pcl::PointXYZRGB> full;
  if (fs::exists(office) && pcl::io::loadPCDFile(office.string(), full) == 0 && full.width == 640) {
    pcl::PointCloud<pcl::PointXYZRGB> crop;
    crop.width = 16;
    crop.height = 12;
    for (uint32_t v = 0; v < crop.height; ++v) {
      for (uint32_t u = 0; u < crop.width; ++u) crop.push_back(full.at(300 + u, 200 + v));
    }
    crop.width = 16;
    crop.height = 12;
    const fs::path tmp = fs::temp_directory_path() / "mapfuse-fuzz-office.pcd";
    if (pcl::io::savePCDFileBinaryCompressed(tmp.string(), crop) == 0) {
      Write("cloud", "office-crop-compressed.pcd", Selector(0, ReadFile(tmp)));
      fs::remove(tmp);
    }
  }
}

// ---- stream frames ----

std::string Frame(uint8_t type, const std::string& payload, bool pose, uint16_t sensor = 0) {
  std::string out = "MFS1";
  out.push_back(static_cast<char>(type));
  out.push_back(pose ? 1 : 0);
  Put(out, sensor);
  Put(out, uint64_t{7});
  Put(out, int64_t{1'000'000'000});
  std::string body;
  if (pose) {
    for (double v : {0.5, -0.2, 0.3, 0.0, 0.0, 0.3826834, 0.9238795}) Put(body, v);
  }
  body += payload;
  Put(out, static_cast<uint32_t>(body.size()));
  Put(out, uint32_t{0});
  return out + body;
}

std::string DepthPayload(uint16_t w, uint16_t h, uint8_t encoding, const std::string& data) {
  std::string p;
  Put(p, w);
  Put(p, h);
  p.push_back(static_cast<char>(encoding));
  p.append(3, '\0');
  Put(p, 5000.0f);
  return p + data;
}

void StreamSeeds(const fs::path& data) {
  // Depth 8 x 6 (raw, zstd) and a 16 x 12 crop of the real TUM depth frame (PNG).
  std::vector<uint16_t> depth(8 * 6);
  for (size_t i = 0; i < depth.size(); ++i) depth[i] = static_cast<uint16_t>(i % 5 == 0 ? 0 : 5000 + 100 * i);
  const std::string raw(reinterpret_cast<const char*>(depth.data()), depth.size() * 2);
  std::string z(ZSTD_compressBound(raw.size()), '\0');
  z.resize(ZSTD_compress(z.data(), z.size(), raw.data(), raw.size(), 3));
  Write("stream_frame", "depth-raw", Frame(1, DepthPayload(8, 6, 0, raw), true, 1));
  Write("stream_frame", "depth-zstd", Frame(1, DepthPayload(8, 6, 1, z), true, 2));
  cv::Mat png16;
  const fs::path tum = data / "open3d-tum-frame" / "TUM_depth.png";
  if (fs::exists(tum)) png16 = cv::imread(tum.string(), cv::IMREAD_UNCHANGED);
  if (png16.empty() || png16.type() != CV_16UC1) {
    png16 = cv::Mat(6, 8, CV_16UC1, depth.data()).clone();
  } else {
    png16 = png16(cv::Rect(300, 200, 16, 12)).clone();
  }
  std::vector<uchar> encoded;
  cv::imencode(".png", png16, encoded);
  Write("stream_frame", "depth-png",
        Frame(1,
              DepthPayload(static_cast<uint16_t>(png16.cols), static_cast<uint16_t>(png16.rows), 2,
                           std::string(encoded.begin(), encoded.end())),
              true, 3));
  // Laser: the first scan of the real Hokuyo log (682 beams over 240 degrees, mm).
  std::vector<float> ranges;
  std::ifstream mines(data / "breezyslam-mines" / "exp1.dat");
  std::string line;
  if (std::getline(mines, line)) {
    std::istringstream fields(line);
    std::vector<double> v;
    for (double x; fields >> x;) v.push_back(x);
    for (size_t i = 24; i + 1 < v.size() && ranges.size() < 682; ++i)
      ranges.push_back(v[i] == 0 ? NAN : static_cast<float>(v[i] / 1000));
  }
  if (ranges.empty()) ranges = {1.0f, 1.5f, NAN, 2.0f, INFINITY, 0.01f};
  std::string laser;
  Put(laser, static_cast<float>(-2.0944));
  Put(laser, static_cast<float>(4.18879 / static_cast<double>(ranges.size())));
  Put(laser, 0.02f);
  Put(laser, 5.6f);
  Put(laser, static_cast<uint32_t>(ranges.size()));
  for (float r : ranges) Put(laser, r);
  Write("stream_frame", "laser", Frame(3, laser, true, 2));
  std::string small_laser;
  for (float v : {-0.5f, 0.25f, 0.0f, INFINITY}) Put(small_laser, v);
  Put(small_laser, uint32_t{4});
  for (float r : {1.0f, NAN, 9.0f, 0.5f}) Put(small_laser, r);
  Write("stream_frame", "laser-small", Frame(3, small_laser, false, 0));
  // Cloud, odometry (planar, 6-DoF), colour (PNG, JPEG), intrinsics.
  std::string cloud;
  Put(cloud, uint32_t{4});
  Put(cloud, uint32_t{0});
  for (float v : {1.f, 0.f, 0.f, 0.f, 1.f, 0.f, 0.f, 0.f, 1.f, 2.f, 2.f, 2.f}) Put(cloud, v);
  Write("stream_frame", "cloud", Frame(5, cloud, true, 0));
  std::string planar(1, '\0');
  planar.append(7, '\0');
  for (double v : {1.0, 2.0, 0.5}) Put(planar, v);
  Write("stream_frame", "odometry-planar", Frame(4, planar, false));
  std::string full(1, '\1');
  full.append(7, '\0');
  for (double v : {1.0, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0}) Put(full, v);
  Write("stream_frame", "odometry-6dof", Frame(4, full, false));
  cv::Mat colour(4, 4, CV_8UC3, cv::Scalar(10, 200, 30));
  std::vector<uchar> png8, jpeg;
  cv::imencode(".png", colour, png8);
  cv::imencode(".jpg", colour, jpeg);
  Write("stream_frame", "colour-png",
        Frame(2, std::string("\1\0\0\0", 4) + std::string(png8.begin(), png8.end()), false));
  Write("stream_frame", "colour-jpeg",
        Frame(2, std::string("\2\0\0\0", 4) + std::string(jpeg.begin(), jpeg.end()), false));
  std::string k;
  for (double v : {525.0, 525.0, 319.5, 239.5}) Put(k, v);
  Put(k, uint32_t{640});
  Put(k, uint32_t{480});
  Write("stream_frame", "intrinsics", Frame(6, k, false));
}

// ---- REST requests ----

void Request(const std::string& name, const char* method, const char* path, const char* type, uint8_t flags,
             const std::string& query, const std::string& body) {
  const size_t index = fuzz::RouteIndex(method, path, type);
  if (index == fuzz::kRouteCount) {
    std::cerr << "make_seeds: no route " << method << ' ' << path << ' ' << type << '\n';
    std::exit(1);
  }
  std::string bytes;
  bytes.push_back(static_cast<char>(index));
  bytes.push_back(static_cast<char>(flags | (query.empty() ? 0 : 2)));
  if (!query.empty()) bytes += query + "\n";
  Write("api", name, bytes + body);
}

void ApiSeeds() {
  const core::OccupancyMap map = RoomMap(0.1);
  constexpr const char* kJson = "application/json";
  Request("info", "GET", "/v1/info", "", 0, "", "");
  Request(
      "create", "POST", "/v1/maps", kJson, 0, "",
      R"({"name":"b","resolution_m":0.05,"sensor_model":{"hit":0.7,"miss":0.4,"clamp_min":0.12,"clamp_max":0.97}})");
  Request("list", "GET", "/v1/maps", "", 0, "", "");
  Request("get", "GET", "/v1/maps/{map}", "", 0, "", "");
  Request("patch", "PATCH", "/v1/maps/{map}", kJson, 0, "", R"({"name":"renamed"})");
  Request("delete", "DELETE", "/v1/maps/{map}", "", 0, "", "");
  Request(
      "scan-json", "POST", "/v1/maps/{map}/scans", kJson, 0, "",
      R"({"origin":[0,0,0],"points":[[1,0,0],[1,0.1,0],[1,0.2,0.1]],"max_range_m":5,"source":{"robot":"r1"}})");
  std::string f32;
  for (float v : {1.f, 0.f, 0.f, 1.f, 0.5f, 0.f, 2.f, 1.f, 0.3f}) Put(f32, v);
  Request("scan-f32", "POST", "/v1/maps/{map}/scans", "application/octet-stream", 0,
          "origin=0,0,0&max_range_m=4", f32);
  core::Points3f points = {{1, 0, 0}, {1, 1, 0}, {0.5f, 0.5f, 0.5f}};
  Request("scan-pcd", "POST", "/v1/maps/{map}/scans", "application/x-pcd", 0, "origin=0,0,0.2",
          api::WritePcd(points));
  Request("scan-ply", "POST", "/v1/maps/{map}/scans", "application/x-ply", 0, "",
          "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float "
          "z\nend_header\n1 0 0\n0 1 0\n");
  Request("points-json", "POST", "/v1/maps/{map}/query/points", kJson, 0, "",
          R"({"points":[[2,0,0.5],[0,0,0]],"version":1})");
  Request("points-f32", "POST", "/v1/maps/{map}/query/points", "application/octet-stream", 0, "version=1",
          f32);
  Request("rays", "POST", "/v1/maps/{map}/query/rays", kJson, 0, "",
          R"({"rays":[{"origin":[0,0,0.5],"direction":[1,0,0],"max_range_m":5}],"ignore_unknown":true})");
  Request("segments", "POST", "/v1/maps/{map}/query/segments", kJson, 0, "",
          R"({"segments":[{"from":[0,0,0.5],"to":[3,0,0.5]},{"from":[-1,-1,0],"to":[1,1,1]}]})");
  Request("segments-issue9", "POST", "/v1/maps/{map}/query/segments", kJson, 0, "",
          R"({"segments":[{"from":[-1600,-1600,-1600],"to":[1600,1600,1600]}]})");
  Request("voxels", "GET", "/v1/maps/{map}/voxels", "", 0, "min=-1,-1,-1&max=3,3,3&state=occupied&limit=100",
          "");
  Request("grid", "GET", "/v1/maps/{map}/grid", "", 0, "z_min=0&z_max=1&format=json", "");
  Request("grid-png", "GET", "/v1/maps/{map}/grid", "", 0, "z_min=0&z_max=1&format=png", "");
  Request("grid-pgm", "GET", "/v1/maps/{map}/grid", "", 0, "format=pgm", "");
  Request("bt", "GET", "/v1/maps/{map}/octomap.bt", "", 0, "version=1", "");
  Request("ot", "GET", "/v1/maps/{map}/octomap.ot", "", 0, "", "");
  Request("cloud", "GET", "/v1/maps/{map}/cloud.pcd", "", 0, "", "");
  Request("import-bt", "POST", "/v1/maps/{map}/octomap", "application/octet-stream", 0, "", Bt(map));
  Request("import-ot", "POST", "/v1/maps/{map}/octomap", "application/octet-stream", 0, "", Ot(map));
  Request("versions", "GET", "/v1/maps/{map}/versions", "", 0, "from=0&to=5", "");
  Request("diff", "GET", "/v1/maps/{map}/diff", "", 0, "from=0&to=1", "");
  Request("diff-json", "GET", "/v1/maps/{map}/diff", "", 0, "from=1&to=0&format=json", "");
  Request("ig-off", "POST", "/v1/maps/{map}/initial-guess", "application/octet-stream", 0,
          "format=off&name=box&units=cm&rpy_deg=0,0,90&translation=1,2,0",
          "OFF\n4 2 0\n0 0 0\n100 0 0\n100 100 0\n0 100 0\n3 0 1 2\n3 0 2 3\n");
  Request("ig-xyz", "POST", "/v1/maps/{map}/initial-guess", "text/x-xyz", 0, "name=pts",
          "# x y z\n1 2 0.5\n1.5,2,0.5\n\n2 2 0.5 9\n");
  Request("ig-list", "GET", "/v1/maps/{map}/initial-guess", "", 0, "", "");
  Request("ig-get", "GET", "/v1/maps/{map}/initial-guess/1", "", 0, "", "");
  Request("ig-delete", "DELETE", "/v1/maps/{map}/initial-guess/1", "", 0, "", "");
  Request("ig-align", "POST", "/v1/maps/{map}/initial-guess/1/align", kJson, 0, "",
          R"({"method":"icp","max_iterations":5})");
  Request("merge-prior", "PUT", "/v1/maps/{map}/merge", kJson, 0, "",
          R"({"initial_guess":1,"strategy":"prior","enclosed":"free","ig_origin":[0,0,0.5]})");
  Request("merge-iterative", "PUT", "/v1/maps/{map}/merge", kJson, 0, "",
          R"({"initial_guess":1,"strategy":"iterative","sequence":["ig","sl"]})");
  Request("compare", "GET", "/v1/maps/{map}/compare", "", 0, "other=1&version=1", "");
  Request("sessions", "GET", "/v1/maps/{map}/sessions", "", 0, "trajectory=true", "");
  Request("points-no-type", "POST", "/v1/maps/{map}/query/points", "", 0, "", R"({"points":[[0,0,0]]})");
  Request("nested", "POST", "/v1/maps", kJson, 0, "", std::string(200, '[') + std::string(200, ']'));
}

}  // namespace

// tools_readers_fuzz: the selector byte (0 breezy, 1 CARMEN, 2 TUM trajectory, 3 TUM file list,
// 4 grid JSON) and the head of each real file the CLI reads.
std::string HeadLines(const fs::path& path, size_t lines) {
  std::ifstream in(path, std::ios::binary);
  std::string out, line;
  for (size_t i = 0; i < lines && std::getline(in, line); ++i) out += line + "\n";
  return out;
}

void ToolsSeeds(const fs::path& data) {
  auto put = [](char selector, const std::string& name, const std::string& text) {
    if (!text.empty()) Write("tools_readers", name, std::string(1, selector) + text);
  };
  if (!data.empty()) {
    put(0, "mines-exp1", HeadLines(data / "breezyslam-mines/exp1.dat", 2));
    put(2, "fr1-xyz-groundtruth", HeadLines(data / "tum-rgbd-trajectories/freiburg1_xyz-groundtruth.txt", 12));
    put(2, "fr2-desk-orb", HeadLines(data / "tum-rgbd-trajectories/fr2_desk_ORB.txt", 12));
    const fs::path intel = data / "carmen-corrected/intel-corrected.log.gz";
    if (fs::exists(intel)) {
      const std::string gz = ReadFile(intel);
      put(1, "intel-gz-head", gz.substr(0, std::min<size_t>(gz.size(), 6000)));  // a gzip stream cut short
    }
  }
  put(1, "carmen-flaser",
      "# CARMEN\nPARAM robot_front_laser_max 81.9\nODOM 0.0 0.0 0.0 0 0 0 1.0 host 1.0\n"
      "FLASER 5 1.0 2.0 3.0 81.9 0.5 0.1 0.2 0.05 0.1 0.2 0.05 1.5 host 1.5\n"
      "FLASER 5 1.1 2.1 3.1 4.0 0.6 0.2 0.2 0.06 0.2 0.2 0.06 1.6 host 1.6\n");
  put(2, "tum-trajectory", "# timestamp tx ty tz qx qy qz qw\n1.0 0 0 0 0 0 0 1\n1.5 1 2 3 0 0 0.7071068 0.7071068\n");
  put(3, "tum-list", "# color images\n1305031102.175304 rgb/1305031102.175304.png\n");
  put(4, "grid", R"({"width":3,"height":2,"resolution_m":0.05,"origin":[0,0],"data":[-1,0,100,70,40,-1]})");
}

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: make_seeds OUT_DIR [DATA_DIR]\n";
    return 2;
  }
  g_out = argv[1];
  const fs::path data = argc > 2 ? fs::path(argv[2]) : fs::path();
  OctomapSeeds(data);
  CodecSeeds();
  MeshSeeds(data);
  CloudSeeds(data);
  StreamSeeds(data);
  ApiSeeds();
  ToolsSeeds(data);
  return 0;
}
