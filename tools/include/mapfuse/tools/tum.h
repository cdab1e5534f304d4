// TUM RGB-D sequence folders (rgb.txt, depth.txt, groundtruth.txt; Sturm et al. 2012 formats):
// `# comments`, then `timestamp filename` or `timestamp tx ty tz qx qy qz qw` per line. Each depth
// image gets the ground-truth camera pose T_map_camera at its timestamp, interpolated between the two
// poses around it (positions linearly, rotations by slerp).
#pragma once

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include "mapfuse/tools/hello.h"
#include "mapfuse/tools/protocol.h"
#include "mapfuse/tools/replay.h"

namespace mapfuse::tools {

/// A line of rgb.txt / depth.txt.
struct TumStampedFile {
  int64_t stamp_ns = 0;
  std::string file;  ///< as written, relative to the sequence folder
  size_t line = 0;
};

/// A line of groundtruth.txt.
struct TumPose {
  int64_t stamp_ns = 0;
  Pose7 T_map_camera = kIdentityPose7;  ///< quaternion normalised
};

/// Reads rgb.txt / depth.txt. Throws InputError (missing file, malformed line with its number).
[[nodiscard]] std::vector<TumStampedFile> ReadTumFileList(const std::filesystem::path& path);
/// Reads groundtruth.txt, sorted by time. Throws InputError (missing file, malformed line, zero
/// quaternion, empty trajectory).
[[nodiscard]] std::vector<TumPose> ReadTumTrajectory(const std::filesystem::path& path);

/// The pose at `stamp_ns`: the exact pose if one has that stamp, else interpolated between the poses
/// just before and just after. nullopt outside [first, last] or if those two poses are more than
/// `max_gap_s` apart. `trajectory` must be sorted by time.
[[nodiscard]] std::optional<Pose7> InterpolatePose(const std::vector<TumPose>& trajectory, int64_t stamp_ns,
                                                   double max_gap_s);

struct TumAssociationOptions {
  double max_pose_gap_s = 0.5;     ///< frames between two poses further apart than this are skipped
  double max_color_diff_s = 0.02;  ///< an rgb.txt image this close to a depth image is its colour image
};

/// One depth image with its pose.
struct TumFrame {
  int64_t stamp_ns = 0;
  std::filesystem::path depth_path;
  std::optional<std::filesystem::path> color_path;  ///< when rgb.txt has one close enough
  Pose7 T_map_camera = kIdentityPose7;
};

struct TumAssociation {
  std::vector<TumFrame> frames;
  size_t depth_images = 0;  ///< lines in depth.txt
  size_t without_pose = 0;  ///< skipped: outside the trajectory or in a gap
};

/// Associates the depth images of a sequence folder with poses (and colour images when rgb.txt exists).
/// Throws InputError (missing depth.txt / groundtruth.txt, malformed lines).
[[nodiscard]] TumAssociation AssociateTum(const std::filesystem::path& dir,
                                          const TumAssociationOptions& options = {});

/// A 16-bit PNG depth image as a protocol payload: the file's bytes unchanged (encoding kPng16), with the
/// size read by decoding it. Throws InputError if it cannot be read or is not a 1-channel 16-bit image.
[[nodiscard]] DepthImage LoadDepthPng(const std::filesystem::path& path, float depth_scale);

/// A file's bytes. Throws InputError.
[[nodiscard]] std::string ReadFileBytes(const std::filesystem::path& path);

/// Options of `mapfuse replay tum`.
struct TumReplayOptions {
  Intrinsics intrinsics;  ///< width and height are taken from the first depth image
  float depth_scale = 5000;
  size_t max_frames = 0;    ///< 0 = all
  size_t stride = 1;        ///< every stride-th associated depth image
  bool send_color = false;  ///< also send the associated colour images (sensor 1)
  /// kClient: frames carry the ground-truth pose; kRgbdSlam: no pose (the server tracks the camera from
  /// the first ground-truth pose on; colour is sent).
  PoseSource pose_source = PoseSource::kClient;
  std::string slam_options_json;  ///< kRgbdSlam: more pose_source fields (docs/rgbd-slam.md)
  std::optional<double> min_range_m;
  std::optional<double> max_range_m;
};

/// The frames that a TUM replay will send, chosen (stride, max_frames) but not loaded yet.
[[nodiscard]] std::vector<TumFrame> SelectTumFrames(const TumAssociation& association,
                                                    const TumReplayOptions& options);

/// The hello of a TUM replay: a depth camera (id 0) with T_base_sensor = identity, since the poses are
/// the camera's; a colour camera (id 1) with send_color or rgbd_slam. `intrinsics` must carry the image
/// size; `first_pose` is rgbd_slam's initial_pose.
[[nodiscard]] SessionConfig TumSession(const TumReplayOptions& options, const Intrinsics& intrinsics,
                                       const Pose7& first_pose = kIdentityPose7);

/// Loads and encodes the frames one by one (depth image, then its colour image with send_color), with
/// T_map_base = the camera pose. Images that cannot be read or have another size than `intrinsics` are
/// skipped with a line on `warnings`. Not thread safe; the source keeps references to its arguments'
/// copies only.
[[nodiscard]] FrameSource TumFrameSource(std::vector<TumFrame> frames, TumReplayOptions options,
                                         Intrinsics intrinsics, std::ostream& warnings);

}  // namespace mapfuse::tools
