#include "mapfuse/tools/tum.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <iterator>
#include <memory>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <ostream>

#include "line_reader.h"
#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

bool Blank(const std::vector<std::string_view>& fields) { return fields.empty() || fields[0].front() == '#'; }

int64_t Stamp(std::string_view field, const std::string& where) {
  const std::optional<int64_t> ns = ParseSecondsToNs(field);
  if (!ns) throw InputError(where + ": timestamp '" + std::string(field) + "' is not a number of seconds");
  return *ns;
}

}  // namespace

std::vector<TumStampedFile> ReadTumFileList(const std::filesystem::path& path) {
  LineReader reader(path);
  std::vector<TumStampedFile> files;
  std::string line;
  while (reader.Next(line)) {
    const std::vector<std::string_view> f = SplitFields(line);
    if (Blank(f)) continue;
    if (f.size() != 2) {
      throw InputError(reader.Where() + ": expected 'timestamp filename', got " + std::to_string(f.size()) +
                       " fields");
    }
    files.push_back({Stamp(f[0], reader.Where()), std::string(f[1]), reader.line_number()});
  }
  return files;
}

std::vector<TumPose> ReadTumTrajectory(const std::filesystem::path& path) {
  LineReader reader(path);
  std::vector<TumPose> poses;
  std::string line;
  while (reader.Next(line)) {
    const std::vector<std::string_view> f = SplitFields(line);
    if (Blank(f)) continue;
    if (f.size() != 8) {
      throw InputError(reader.Where() + ": expected 'timestamp tx ty tz qx qy qz qw', got " +
                       std::to_string(f.size()) + " fields");
    }
    TumPose pose;
    pose.stamp_ns = Stamp(f[0], reader.Where());
    for (size_t i = 0; i < 7; ++i) {
      const std::optional<double> v = ParseDouble(f[1 + i]);
      if (!v) throw InputError(reader.Where() + ": '" + std::string(f[1 + i]) + "' is not a finite number");
      pose.T_map_camera[i] = *v;
    }
    const double norm =
        std::sqrt(pose.T_map_camera[3] * pose.T_map_camera[3] + pose.T_map_camera[4] * pose.T_map_camera[4] +
                  pose.T_map_camera[5] * pose.T_map_camera[5] + pose.T_map_camera[6] * pose.T_map_camera[6]);
    if (norm < 1e-6) throw InputError(reader.Where() + ": the quaternion is zero");
    for (size_t i = 3; i < 7; ++i) pose.T_map_camera[i] /= norm;
    poses.push_back(pose);
  }
  if (poses.empty()) throw InputError(path.string() + ": no pose in the trajectory");
  std::stable_sort(poses.begin(), poses.end(),
                   [](const TumPose& a, const TumPose& b) { return a.stamp_ns < b.stamp_ns; });
  return poses;
}

std::optional<Pose7> InterpolatePose(const std::vector<TumPose>& trajectory, int64_t stamp_ns,
                                     double max_gap_s) {
  if (trajectory.empty() || stamp_ns < trajectory.front().stamp_ns || stamp_ns > trajectory.back().stamp_ns) {
    return std::nullopt;
  }
  const auto after = std::lower_bound(trajectory.begin(), trajectory.end(), stamp_ns,
                                      [](const TumPose& p, int64_t t) { return p.stamp_ns < t; });
  if (after->stamp_ns == stamp_ns) return after->T_map_camera;
  const auto before = std::prev(after);
  const double gap_s = static_cast<double>(after->stamp_ns - before->stamp_ns) * 1e-9;
  if (gap_s > max_gap_s) return std::nullopt;
  const double s = static_cast<double>(stamp_ns - before->stamp_ns) /
                   static_cast<double>(after->stamp_ns - before->stamp_ns);
  const Pose7& a = before->T_map_camera;
  const Pose7& b = after->T_map_camera;
  const Eigen::Quaterniond qa(a[6], a[3], a[4], a[5]);
  const Eigen::Quaterniond qb(b[6], b[3], b[4], b[5]);
  const Eigen::Quaterniond q = qa.slerp(s, qb).normalized();
  Pose7 out;
  for (size_t i = 0; i < 3; ++i) out[i] = a[i] + s * (b[i] - a[i]);
  out[3] = q.x();
  out[4] = q.y();
  out[5] = q.z();
  out[6] = q.w();
  return out;
}

TumAssociation AssociateTum(const std::filesystem::path& dir, const TumAssociationOptions& options) {
  std::error_code ec;
  if (!std::filesystem::is_directory(dir, ec)) throw InputError(dir.string() + ": not a TUM sequence folder");
  const std::vector<TumStampedFile> depth = ReadTumFileList(dir / "depth.txt");
  const std::vector<TumPose> trajectory = ReadTumTrajectory(dir / "groundtruth.txt");
  std::vector<TumStampedFile> rgb;
  if (std::filesystem::exists(dir / "rgb.txt", ec)) rgb = ReadTumFileList(dir / "rgb.txt");
  std::stable_sort(rgb.begin(), rgb.end(),
                   [](const auto& a, const auto& b) { return a.stamp_ns < b.stamp_ns; });
  const auto max_color_diff_ns = static_cast<int64_t>(options.max_color_diff_s * 1e9);

  TumAssociation out;
  out.depth_images = depth.size();
  for (const TumStampedFile& d : depth) {
    const std::optional<Pose7> pose = InterpolatePose(trajectory, d.stamp_ns, options.max_pose_gap_s);
    if (!pose) {
      ++out.without_pose;
      continue;
    }
    TumFrame frame;
    frame.stamp_ns = d.stamp_ns;
    frame.depth_path = dir / d.file;
    frame.T_map_camera = *pose;
    // Nearest colour image in time.
    const auto it = std::lower_bound(rgb.begin(), rgb.end(), d.stamp_ns,
                                     [](const TumStampedFile& f, int64_t t) { return f.stamp_ns < t; });
    const TumStampedFile* best = nullptr;
    if (it != rgb.end()) best = &*it;
    if (it != rgb.begin() &&
        (best == nullptr || d.stamp_ns - std::prev(it)->stamp_ns < best->stamp_ns - d.stamp_ns)) {
      best = &*std::prev(it);
    }
    if (best != nullptr && std::llabs(best->stamp_ns - d.stamp_ns) <= max_color_diff_ns)
      frame.color_path = dir / best->file;
    out.frames.push_back(std::move(frame));
  }
  return out;
}

std::string ReadFileBytes(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError("cannot open " + path.string());
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) throw InputError("cannot read " + path.string());
  return bytes;
}

DepthImage LoadDepthPng(const std::filesystem::path& path, float depth_scale) {
  DepthImage image;
  image.data = ReadFileBytes(path);
  const cv::Mat raw(1, static_cast<int>(image.data.size()), CV_8UC1, image.data.data());
  cv::Mat decoded;
  try {
    decoded = cv::imdecode(raw, cv::IMREAD_UNCHANGED);
  } catch (const cv::Exception& e) {
    throw InputError(path.string() + ": cannot decode: " + e.what());
  }
  if (decoded.empty()) throw InputError(path.string() + ": not an image OpenCV can decode");
  if (decoded.type() != CV_16UC1) {
    throw InputError(path.string() + ": not a 16-bit single-channel depth image (OpenCV type " +
                     std::to_string(decoded.type()) + ")");
  }
  if (image.data.size() < 8 || image.data.compare(0, 8, "\x89PNG\r\n\x1a\n") != 0) {
    throw InputError(path.string() + ": a 16-bit image but not a PNG file");
  }
  if (decoded.cols > 4096 || decoded.rows > 4096)
    throw InputError(path.string() + ": larger than 4096 x 4096");
  image.width = static_cast<uint16_t>(decoded.cols);
  image.height = static_cast<uint16_t>(decoded.rows);
  image.encoding = DepthEncoding::kPng16;
  image.depth_scale = depth_scale;
  return image;
}

std::vector<TumFrame> SelectTumFrames(const TumAssociation& association, const TumReplayOptions& options) {
  std::vector<TumFrame> out;
  const size_t stride = std::max<size_t>(1, options.stride);
  for (size_t i = 0; i < association.frames.size(); i += stride) {
    if (options.max_frames != 0 && out.size() >= options.max_frames) break;
    out.push_back(association.frames[i]);
  }
  return out;
}

SessionConfig TumSession(const TumReplayOptions& options, const Intrinsics& intrinsics, const Pose7& first_pose) {
  SessionConfig config;
  config.robot = "tum";
  config.pose_source = options.pose_source == PoseSource::kRgbdSlam ? PoseSource::kRgbdSlam : PoseSource::kClient;
  if (config.pose_source == PoseSource::kRgbdSlam) {
    config.initial_pose = first_pose;
    config.rbpf_options_json = options.slam_options_json;
  }
  SensorConfig depth;
  depth.id = 0;
  depth.type = SensorType::kDepth;
  depth.name = "depth";
  depth.T_base_sensor = kIdentityPose7;
  depth.intrinsics = intrinsics;
  depth.min_range_m = options.min_range_m;
  depth.max_range_m = options.max_range_m;
  config.sensors.push_back(depth);
  if (options.send_color || config.pose_source == PoseSource::kRgbdSlam) {
    SensorConfig color;
    color.id = 1;
    color.type = SensorType::kColor;
    color.name = "rgb";
    config.sensors.push_back(color);
  }
  return config;
}

FrameSource TumFrameSource(std::vector<TumFrame> frames, TumReplayOptions options, Intrinsics intrinsics,
                           std::ostream& warnings) {
  struct State {
    std::vector<TumFrame> frames;
    TumReplayOptions options;
    Intrinsics intrinsics;
    size_t next = 0;
    std::optional<OutgoingFrame> pending_color;
  };
  auto state =
      std::make_shared<State>(State{std::move(frames), std::move(options), intrinsics, 0, std::nullopt});
  return [state, &warnings]() -> std::optional<OutgoingFrame> {
    if (state->pending_color) {
      std::optional<OutgoingFrame> color = std::move(state->pending_color);
      state->pending_color.reset();
      return color;
    }
    while (state->next < state->frames.size()) {
      const TumFrame& frame = state->frames[state->next++];
      DepthImage image;
      try {
        image = LoadDepthPng(frame.depth_path, state->options.depth_scale);
      } catch (const InputError& e) {
        warnings << "skipped: " << e.what() << "\n";
        continue;
      }
      if (image.width != state->intrinsics.width || image.height != state->intrinsics.height) {
        warnings << "skipped: " << frame.depth_path.string() << " is " << image.width << "x" << image.height
                 << ", the first depth image " << state->intrinsics.width << "x" << state->intrinsics.height
                 << "\n";
        continue;
      }
      FrameMeta meta;
      meta.sensor_id = 0;
      meta.stamp_ns = frame.stamp_ns;
      const bool slam = state->options.pose_source == PoseSource::kRgbdSlam;
      if (!slam) meta.T_map_base = frame.T_map_camera;  // the server's tracker finds the pose itself
      if ((state->options.send_color || slam) && frame.color_path) {
        try {
          const std::string bytes = ReadFileBytes(*frame.color_path);
          const bool jpeg = bytes.size() >= 2 && static_cast<uint8_t>(bytes[0]) == 0xff &&
                            static_cast<uint8_t>(bytes[1]) == 0xd8;
          FrameMeta color_meta = meta;
          color_meta.sensor_id = 1;
          state->pending_color = OutgoingFrame{
              FrameType::kColorImage, frame.stamp_ns,
              EncodeColorImage(color_meta, jpeg ? ColorEncoding::kJpeg : ColorEncoding::kPng, bytes)};
        } catch (const InputError& e) {
          warnings << "colour image skipped: " << e.what() << "\n";
        }
      }
      return OutgoingFrame{FrameType::kDepthImage, frame.stamp_ns, EncodeDepthImage(meta, image)};
    }
    return std::nullopt;
  };
}

}  // namespace mapfuse::tools
