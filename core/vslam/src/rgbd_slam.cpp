#include "mapfuse/vslam/rgbd_slam.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/features2d.hpp>
#include <string>

#include "bag_of_words.h"
#include "mapfuse/core/error.h"
#include "mapfuse/vslam/pose_graph.h"
#include "pose_refinement.h"

namespace mapfuse::vslam {
namespace {

constexpr int kDescriptorBytes = 32;
constexpr int kGridCellPx = 16;

// Bits set in x, by SWAR arithmetic: without -mpopcnt (the build targets plain x86-64)
// __builtin_popcountll is a call to libgcc's __popcountdi2: 8 % of the bench's CPU samples (perf).
inline int PopCount(uint64_t x) {
  x = x - ((x >> 1) & 0x5555555555555555ULL);
  x = (x & 0x3333333333333333ULL) + ((x >> 2) & 0x3333333333333333ULL);
  x = (x + (x >> 4)) & 0x0F0F0F0F0F0F0F0FULL;
  return static_cast<int>((x * 0x0101010101010101ULL) >> 56);
}

int Hamming(const uint8_t* a, const uint8_t* b) {
  int d = 0;
  for (int i = 0; i < kDescriptorBytes; i += 8) {
    uint64_t x, y;
    std::memcpy(&x, a + i, 8);
    std::memcpy(&y, b + i, 8);
    d += PopCount(x ^ y);
  }
  return d;
}

// The nearest and second-nearest descriptor of a search, for the distance and ratio tests.
struct NearestTwo {
  int d1 = std::numeric_limits<int>::max(), d2 = std::numeric_limits<int>::max(), arg = -1;
  void Add(int d, int candidate) {
    if (d < d1) {
      d2 = d1;
      d1 = d;
      arg = candidate;
    } else if (d < d2) {
      d2 = d;
    }
  }
  /// A match within max_distance bits, clearly nearer than the second (Lowe's ratio), if any second.
  [[nodiscard]] bool Accepted(int max_distance, double ratio) const {
    return arg >= 0 && d1 <= max_distance && (d2 == std::numeric_limits<int>::max() || d1 <= ratio * d2);
  }
};

// The ORB keypoints of a frame, their descriptors and (where the depth is trusted) their 3D points in
// the camera frame.
struct Features {
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat descriptors;  // rows of 32 bytes
  std::vector<Eigen::Vector3d> points_camera;
  std::vector<uint8_t> has_depth;
  std::vector<std::vector<int>> grid;  // keypoint indices per kGridCellPx cell
  int grid_cols = 0, grid_rows = 0;
};

// A keyframe keeps only its keypoints with depth: they are the map's points.
struct Keyframe {
  int64_t stamp_ns = 0;
  Eigen::Isometry3d T_world_camera = Eigen::Isometry3d::Identity();
  std::vector<cv::Point2f> pixels;
  std::vector<uint8_t> octaves;
  cv::Mat descriptors;
  std::vector<Eigen::Vector3d> points_camera;
};

struct Anchor {
  uint64_t frame_id = 0;
  int64_t stamp_ns = 0;
  size_t keyframe = 0;
  Eigen::Isometry3d T_keyframe_camera = Eigen::Isometry3d::Identity();
};

struct Match {
  int keypoint = 0;  // in the current frame
  Eigen::Vector3d point_world;
  int distance = 0;
  double point_sigma_m = 0;  // of the map point's depth, as measured by its keyframe
};

Eigen::Isometry3d FromRvecTvec(const cv::Mat& rvec, const cv::Mat& tvec) {  // T_camera_world
  cv::Mat r;
  cv::Rodrigues(rvec, r);
  Eigen::Matrix3d rot;
  cv::cv2eigen(r, rot);
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() = rot;
  t.translation() = Eigen::Vector3d(tvec.at<double>(0), tvec.at<double>(1), tvec.at<double>(2));
  return t;
}

void ToRvecTvec(const Eigen::Isometry3d& T_camera_world, cv::Mat& rvec, cv::Mat& tvec) {
  cv::Mat r;
  const Eigen::Matrix3d rot = T_camera_world.linear();
  cv::eigen2cv(rot, r);
  cv::Rodrigues(r, rvec);
  tvec = (cv::Mat_<double>(3, 1) << T_camera_world.translation().x(), T_camera_world.translation().y(),
          T_camera_world.translation().z());
}

double RotationAngle(const Eigen::Isometry3d& t) { return Eigen::AngleAxisd(t.linear()).angle(); }

}  // namespace

struct RgbdSlam::Impl {
  RgbdSlamOptions options;
  PinholeCamera camera;
  cv::Mat K;
  cv::Ptr<cv::ORB> orb;
  BagOfWords bow;
  std::vector<Keyframe> keyframes;
  std::vector<Anchor> anchors;
  Eigen::Isometry3d T_initial = Eigen::Isometry3d::Identity();
  // Tracking state.
  bool lost = false;
  bool have_last = false;
  Eigen::Isometry3d T_last = Eigen::Isometry3d::Identity();      // world_camera of the last tracked frame
  Eigen::Isometry3d velocity = Eigen::Isometry3d::Identity();    // T_last_prev^-1 ... : last^-1 * current motion
  size_t reference = 0;     // the keyframe frames are anchored to
  int reference_points = 0; // its points
  size_t loops = 0;
  std::vector<PoseGraphEdge> odometry_edges;  // keyframe k-1 -> k, as tracked
  std::vector<PoseGraphEdge> loop_edges;

  Impl(const RgbdSlamOptions& o, const PinholeCamera& c) : options(o), camera(c), bow(o.seed) {
    K = (cv::Mat_<double>(3, 3) << c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1);
    orb = cv::ORB::create(o.orb.features, static_cast<float>(o.orb.scale_factor), o.orb.levels, 19, 0, 2,
                          cv::ORB::HARRIS_SCORE, 31, o.orb.fast_threshold);
  }

  // Standard deviation of a keypoint's depth at depth z (the sensor model of the options).
  double DepthSigma(double z) const {
    return options.depth_sigma_base_m + options.depth_sigma_quadratic_per_m * (z - 0.4) * (z - 0.4);
  }

  Features Extract(const RgbdImage& image) const {
    Features f;
    const cv::Mat gray(camera.height, camera.width, CV_8UC1, const_cast<uint8_t*>(image.gray));
    orb->detectAndCompute(gray, cv::noArray(), f.keypoints, f.descriptors);
    // OpenCV scales a level's keypoint by s = scale_factor^level as x s, but pixel centres sit at
    // integers on every level: the position in the full image is (x + 0.5) s - 0.5, up to 1.3 px
    // further at level 7 (biasing poses from far, coarse features).
    for (cv::KeyPoint& k : f.keypoints) {
      const float s = static_cast<float>(std::pow(options.orb.scale_factor, k.octave));
      k.pt += cv::Point2f(0.5f * (s - 1), 0.5f * (s - 1));
    }
    f.points_camera.resize(f.keypoints.size(), Eigen::Vector3d::Zero());
    f.has_depth.assign(f.keypoints.size(), 0);
    f.grid_cols = (camera.width + kGridCellPx - 1) / kGridCellPx;
    f.grid_rows = (camera.height + kGridCellPx - 1) / kGridCellPx;
    f.grid.assign(static_cast<size_t>(f.grid_cols) * f.grid_rows, {});
    for (size_t i = 0; i < f.keypoints.size(); ++i) {
      const cv::Point2f& p = f.keypoints[i].pt;
      const int u = std::clamp(static_cast<int>(std::lround(p.x)), 0, camera.width - 1);
      const int v = std::clamp(static_cast<int>(std::lround(p.y)), 0, camera.height - 1);
      f.grid[static_cast<size_t>(v / kGridCellPx) * f.grid_cols + u / kGridCellPx].push_back(static_cast<int>(i));
      // Depth at the keypoint, refused on a depth edge (foreground or background is a guess there).
      double lo = std::numeric_limits<double>::infinity(), hi = 0;
      double sum = 0, sum_u = 0, sum_v = 0;  // of z, du z, dv z: a plane fit z = a + b du + c dv
      bool complete = true;
      for (int dv = -1; dv <= 1 && complete; ++dv) {
        for (int du = -1; du <= 1; ++du) {
          const int uu = std::clamp(u + du, 0, camera.width - 1), vv = std::clamp(v + dv, 0, camera.height - 1);
          const float z = image.depth_m[static_cast<size_t>(vv) * camera.width + uu];
          if (!(z > 0) || !std::isfinite(z)) {
            complete = false;
            break;
          }
          lo = std::min(lo, static_cast<double>(z));
          hi = std::max(hi, static_cast<double>(z));
          sum += z;
          sum_u += du * z;
          sum_v += dv * z;
        }
      }
      if (!complete) continue;
      // The 3 x 3 neighbourhood (no depth edge in it) fitted by a plane, read at the keypoint's
      // sub-pixel position: a third of one pixel's noise where the noise is independent per pixel,
      // and no slope error from reading depth at the rounded pixel.
      const double z = options.depth_plane_fit
                           ? sum / 9 + sum_u / 6 * (p.x - u) + sum_v / 6 * (p.y - v)
                           : image.depth_m[static_cast<size_t>(v) * camera.width + u];
      if (z < options.min_depth_m || z > options.max_depth_m || hi - lo > options.max_depth_edge_fraction * z) {
        continue;
      }
      f.points_camera[i] = Eigen::Vector3d((p.x - camera.cx) * z / camera.fx, (p.y - camera.cy) * z / camera.fy, z);
      f.has_depth[i] = 1;
    }
    return f;
  }

  // Matches map points (world frame, with descriptors) to the frame's keypoints near their projection
  // at T_world_camera: best Hamming distance within the radius, ratio-tested, one map point per keypoint.
  std::vector<Match> MatchByProjection(const Features& f, const Eigen::Isometry3d& T_world_camera,
                                       double radius_px) const {
    const Eigen::Isometry3d T_camera_world = T_world_camera.inverse();
    std::vector<Match> best(f.keypoints.size());
    std::vector<int> best_distance(f.keypoints.size(), std::numeric_limits<int>::max());
    const size_t first = keyframes.size() > options.local_map_keyframes ? keyframes.size() - options.local_map_keyframes : 0;
    // The reference keyframe is always in the local map (after a relocalisation it may be older).
    std::vector<size_t> local;
    for (size_t k = first; k < keyframes.size(); ++k) local.push_back(k);
    if (reference < first) local.insert(local.begin(), reference);  // oldest first
    const int reach = static_cast<int>(std::ceil(radius_px / kGridCellPx));
    for (const size_t k : local) {
      const Keyframe& kf = keyframes[k];
      const Eigen::Isometry3d T_camera_kf = T_camera_world * kf.T_world_camera;
      for (size_t i = 0; i < kf.points_camera.size(); ++i) {
        const Eigen::Vector3d pc = T_camera_kf * kf.points_camera[i];
        if (pc.z() < 0.1) continue;
        const double u = camera.fx * pc.x() / pc.z() + camera.cx, v = camera.fy * pc.y() / pc.z() + camera.cy;
        if (u < 0 || v < 0 || u >= camera.width || v >= camera.height) continue;
        const int cu = static_cast<int>(u) / kGridCellPx, cv_ = static_cast<int>(v) / kGridCellPx;
        NearestTwo nearest;
        const uint8_t* desc = kf.descriptors.ptr<uint8_t>(static_cast<int>(i));
        for (int gy = std::max(0, cv_ - reach); gy <= std::min(f.grid_rows - 1, cv_ + reach); ++gy) {
          for (int gx = std::max(0, cu - reach); gx <= std::min(f.grid_cols - 1, cu + reach); ++gx) {
            for (const int c : f.grid[static_cast<size_t>(gy) * f.grid_cols + gx]) {
              const cv::Point2f& p = f.keypoints[c].pt;
              if ((p.x - u) * (p.x - u) + (p.y - v) * (p.y - v) > radius_px * radius_px) continue;
              nearest.Add(Hamming(desc, f.descriptors.ptr<uint8_t>(c)), c);
            }
          }
        }
        if (!nearest.Accepted(options.max_descriptor_distance, options.match_ratio)) continue;
        const int arg = nearest.arg, d1 = nearest.d1;
        // Keypoints are matched oldest keyframe first: a newer keyframe's point (the same corner,
        // measured again from a pose that carries more drift) takes over only if clearly closer.
        if (best_distance[arg] == std::numeric_limits<int>::max() || d1 + options.newer_point_margin_bits < best_distance[arg]) {
          best_distance[arg] = d1;
          best[arg] = Match{arg, kf.T_world_camera * kf.points_camera[i], d1, DepthSigma(kf.points_camera[i].z())};
        }
      }
    }
    std::vector<Match> out;
    for (size_t i = 0; i < best.size(); ++i) {
      if (best_distance[i] != std::numeric_limits<int>::max()) out.push_back(best[i]);
    }
    return out;
  }

  // Brute-force ratio-tested matches of the frame's keypoints against one keyframe's points.
  std::vector<Match> MatchAgainstKeyframe(const Features& f, const Keyframe& kf, bool world) const {
    std::vector<Match> out;
    if (f.descriptors.empty() || kf.descriptors.empty()) return out;
    std::vector<int> best_distance(f.keypoints.size(), std::numeric_limits<int>::max());
    std::vector<Match> best(f.keypoints.size());
    for (int i = 0; i < kf.descriptors.rows; ++i) {
      const uint8_t* desc = kf.descriptors.ptr<uint8_t>(i);
      NearestTwo nearest;
      for (int c = 0; c < f.descriptors.rows; ++c) nearest.Add(Hamming(desc, f.descriptors.ptr<uint8_t>(c)), c);
      if (!nearest.Accepted(options.max_descriptor_distance, options.match_ratio)) continue;
      const int arg = nearest.arg, d1 = nearest.d1;
      if (d1 < best_distance[arg]) {
        best_distance[arg] = d1;
        const Eigen::Vector3d p = world ? Eigen::Vector3d(kf.T_world_camera * kf.points_camera[i]) : kf.points_camera[i];
        best[arg] = Match{arg, p, d1, DepthSigma(kf.points_camera[i].z())};
      }
    }
    for (size_t i = 0; i < best.size(); ++i) {
      if (best_distance[i] != std::numeric_limits<int>::max()) out.push_back(best[i]);
    }
    return out;
  }

  // PnP RANSAC then Levenberg-Marquardt on the inliers. Returns the inlier count and T_world_camera
  // (points in `matches` are in the frame the pose is wanted in).
  int SolvePose(const Features& f, const std::vector<Match>& matches, Eigen::Isometry3d& T_world_camera,
                bool use_guess) const {
    if (static_cast<int>(matches.size()) < std::max(6, options.min_inliers / 2)) return 0;
    std::vector<cv::Point3d> object;
    std::vector<cv::Point2d> image;
    for (const Match& m : matches) {
      object.emplace_back(m.point_world.x(), m.point_world.y(), m.point_world.z());
      image.emplace_back(f.keypoints[m.keypoint].pt.x, f.keypoints[m.keypoint].pt.y);
    }
    cv::Mat rvec, tvec;
    ToRvecTvec(T_world_camera.inverse(), rvec, tvec);
    std::vector<int> inliers;
    const bool ok = cv::solvePnPRansac(object, image, K, cv::noArray(), rvec, tvec, use_guess, options.ransac_iterations,
                                       static_cast<float>(options.ransac_reprojection_px), 0.999, inliers,
                                       cv::SOLVEPNP_ITERATIVE);
    if (!ok || static_cast<int>(inliers.size()) < 6) return 0;
    if (options.motion_only_ba) {
      // Motion-only bundle adjustment on every match, from the RANSAC pose and its inliers.
      std::vector<PoseObservation> observations(matches.size());
      std::vector<uint8_t> in(matches.size(), 0);
      for (const int i : inliers) in[i] = 1;
      for (size_t i = 0; i < matches.size(); ++i) {
        const Match& m = matches[i];
        PoseObservation& o = observations[i];
        o.point = m.point_world;
        o.pixel = Eigen::Vector2d(image[i].x, image[i].y);
        o.pixel_sigma_px = options.pixel_sigma_px * std::pow(options.orb.scale_factor, f.keypoints[m.keypoint].octave);
        if (!f.has_depth.empty() && f.has_depth[m.keypoint] && options.depth_residuals) {
          o.depth_m = f.points_camera[m.keypoint].z();
          const double sigma = DepthSigma(o.depth_m);
          o.depth_sigma_m = std::sqrt(sigma * sigma + m.point_sigma_m * m.point_sigma_m);
        }
      }
      const Eigen::Isometry3d T_ransac = FromRvecTvec(rvec, tvec).inverse();
      const PoseRefinementResult r = RefinePose(camera, observations, T_ransac, std::move(in));
      if (!r.ok) return 0;
      T_world_camera = r.T_world_camera;
      return r.inliers;
    }
    // Refine on the inliers, then once more on the inliers of the refined pose.
    for (int pass = 0; pass < 2; ++pass) {
      std::vector<cv::Point3d> in_object;
      std::vector<cv::Point2d> in_image;
      for (const int i : inliers) {
        in_object.push_back(object[i]);
        in_image.push_back(image[i]);
      }
      if (in_object.size() < 6) return 0;
      cv::solvePnPRefineLM(in_object, in_image, K, cv::noArray(), rvec, tvec);
      std::vector<cv::Point2d> projected;
      cv::projectPoints(object, rvec, tvec, K, cv::noArray(), projected);
      inliers.clear();
      for (size_t i = 0; i < object.size(); ++i) {
        const cv::Point2d d = projected[i] - image[i];
        if (d.dot(d) <= options.ransac_reprojection_px * options.ransac_reprojection_px) inliers.push_back(static_cast<int>(i));
      }
    }
    const Eigen::Isometry3d T = FromRvecTvec(rvec, tvec).inverse();
    if (!T.matrix().allFinite()) return 0;
    T_world_camera = T;
    return static_cast<int>(inliers.size());
  }

  void AddKeyframe(const Features& f, int64_t stamp_ns, const Eigen::Isometry3d& T_world_camera) {
    Keyframe kf;
    kf.stamp_ns = stamp_ns;
    kf.T_world_camera = T_world_camera;
    std::vector<int> rows;
    for (size_t i = 0; i < f.keypoints.size(); ++i) {
      if (!f.has_depth[i]) continue;
      rows.push_back(static_cast<int>(i));
      kf.pixels.push_back(f.keypoints[i].pt);
      kf.octaves.push_back(static_cast<uint8_t>(f.keypoints[i].octave));
      kf.points_camera.push_back(f.points_camera[i]);
    }
    kf.descriptors.create(static_cast<int>(rows.size()), kDescriptorBytes, CV_8UC1);
    for (size_t r = 0; r < rows.size(); ++r) f.descriptors.row(rows[r]).copyTo(kf.descriptors.row(static_cast<int>(r)));
    bow.Add(bow.Words(kf.descriptors.data, static_cast<size_t>(kf.descriptors.rows)));
    if (!keyframes.empty()) {
      // The tracked motion from the previous keyframe, kept as measured for every later optimisation.
      PoseGraphEdge e;
      e.from = keyframes.size() - 1;
      e.to = keyframes.size();
      e.T_from_to = keyframes.back().T_world_camera.inverse() * T_world_camera;
      e.information = InformationFromSigmas(0.01, 0.005);
      odometry_edges.push_back(e);
    }
    keyframes.push_back(std::move(kf));
    reference = keyframes.size() - 1;
    reference_points = static_cast<int>(rows.size());
  }

  // Place recognition for the newest keyframe against the older ones; on a verified loop, the pose
  // graph moves every keyframe. Returns whether a loop closed.
  bool CloseLoop() {
    const size_t newest = keyframes.size() - 1;
    if (!options.loop_closure || newest < options.loop_min_separation_keyframes) return false;
    const Keyframe& kf = keyframes[newest];
    const WordCounts words = bow.Words(kf.descriptors.data, static_cast<size_t>(kf.descriptors.rows));
    const auto candidates =
        bow.Query(words, newest + 1 - options.loop_min_separation_keyframes, options.loop_min_score, options.loop_candidates);
    // The newest keyframe as a frame, for matching.
    Features f;
    for (size_t i = 0; i < kf.pixels.size(); ++i) {
      f.keypoints.emplace_back(kf.pixels[i], 1.0f, -1.0f, 0.0f, static_cast<int>(kf.octaves[i]));
    }
    f.descriptors = kf.descriptors;
    f.points_camera = kf.points_camera;
    f.has_depth.assign(kf.points_camera.size(), 1);
    for (const auto& [score, candidate] : candidates) {
      const std::vector<Match> matches = MatchAgainstKeyframe(f, keyframes[candidate], /*world=*/false);
      Eigen::Isometry3d T_candidate_new = keyframes[candidate].T_world_camera.inverse() * kf.T_world_camera;
      if (static_cast<int>(matches.size()) < options.loop_min_inliers) continue;
      const int inliers = SolvePose(f, matches, T_candidate_new, /*use_guess=*/false);
      if (inliers < options.loop_min_inliers) continue;
      // Depth agrees: the new keyframe's own 3D points land on the candidate's within 10 cm (median).
      std::vector<double> gaps;
      for (const Match& m : matches) {
        const Eigen::Vector3d p = T_candidate_new * kf.points_camera[m.keypoint];
        gaps.push_back((p - m.point_world).norm());
      }
      std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
      if (gaps[gaps.size() / 2] > 0.10) continue;
      PoseGraphEdge edge;
      edge.from = candidate;
      edge.to = newest;
      edge.T_from_to = T_candidate_new;
      edge.information = InformationFromSigmas(0.01, 0.005);
      loop_edges.push_back(edge);
      Optimize();
      ++loops;
      return true;
    }
    return false;
  }

  void Optimize() {
    std::vector<Eigen::Isometry3d> initial;
    for (const Keyframe& k : keyframes) initial.push_back(k.T_world_camera);
    // Consecutive keyframes: their tracked relative pose (frame-to-map tracking makes it good to about
    // a centimetre and a few tenths of a degree), then the loops.
    std::vector<PoseGraphEdge> edges = odometry_edges;
    edges.insert(edges.end(), loop_edges.begin(), loop_edges.end());
    PoseGraphOptions po;
    po.max_time_s = options.pose_graph_max_time_s;
    const PoseGraphResult r = OptimizePoseGraph(initial, edges, {0}, po);
    if (r.T_map_node.size() != keyframes.size()) return;
    const Eigen::Isometry3d old_last_kf = keyframes.back().T_world_camera;
    for (size_t k = 0; k < keyframes.size(); ++k) keyframes[k].T_world_camera = r.T_map_node[k];
    // The tracker's last pose follows the newest keyframe.
    T_last = keyframes.back().T_world_camera * old_last_kf.inverse() * T_last;
  }
};

RgbdSlam::RgbdSlam(const RgbdSlamOptions& options, const PinholeCamera& camera, const Eigen::Isometry3d& T_initial) {
  const auto bad = [](const std::string& what) { core::ThrowInvalid("invalid_rgbd_slam_options", what); };
  if (!(camera.fx > 0) || !(camera.fy > 0) || !std::isfinite(camera.cx) || !std::isfinite(camera.cy) ||
      camera.width < 16 || camera.height < 16 || camera.width > 8192 || camera.height > 8192) {
    bad("the camera needs fx, fy > 0, finite cx, cy and 16..8192 pixels a side");
  }
  if (options.orb.features < 50 || options.orb.features > 20000) bad("orb.features must be 50..20000");
  if (!(options.orb.scale_factor >= 1.05 && options.orb.scale_factor <= 2)) bad("orb.scale_factor must be 1.05..2");
  if (options.orb.levels < 1 || options.orb.levels > 16) bad("orb.levels must be 1..16");
  if (options.orb.fast_threshold < 1 || options.orb.fast_threshold > 100) bad("orb.fast_threshold must be 1..100");
  if (!(options.min_depth_m > 0) || !(options.max_depth_m > options.min_depth_m) || !std::isfinite(options.max_depth_m)) {
    bad("min_depth_m must be > 0 and max_depth_m above it");
  }
  if (!(options.match_ratio > 0 && options.match_ratio <= 1)) bad("match_ratio must be in (0, 1]");
  if (!(options.search_radius_px > 0 && options.search_radius_px <= 200)) bad("search_radius_px must be in (0, 200]");
  if (!(options.ransac_reprojection_px > 0 && options.ransac_reprojection_px <= 50)) bad("ransac_reprojection_px must be in (0, 50]");
  if (options.min_inliers < 6 || options.loop_min_inliers < 6) bad("min_inliers and loop_min_inliers must be >= 6");
  if (options.local_map_keyframes < 1 || options.max_keyframes < 1) bad("local_map_keyframes and max_keyframes must be >= 1");
  if (!(options.pixel_sigma_px > 0 && options.pixel_sigma_px <= 50)) bad("pixel_sigma_px must be in (0, 50]");
  if (!(options.depth_sigma_base_m > 0 && options.depth_sigma_base_m <= 1) ||
      !(options.depth_sigma_quadratic_per_m >= 0 && options.depth_sigma_quadratic_per_m <= 1)) {
    bad("depth_sigma_base_m must be in (0, 1] and depth_sigma_quadratic_per_m in [0, 1]");
  }
  if (!(options.min_inlier_fraction >= 0 && options.min_inlier_fraction <= 1)) bad("min_inlier_fraction must be in [0, 1]");
  if (options.newer_point_margin_bits < 0 || options.newer_point_margin_bits > 256) bad("newer_point_margin_bits must be 0..256");
  if (!T_initial.matrix().allFinite()) bad("the initial pose is not finite");
  impl_ = std::make_unique<Impl>(options, camera);
  impl_->T_initial = T_initial;
}

RgbdSlam::~RgbdSlam() = default;

TrackResult RgbdSlam::Track(uint64_t frame_id, const RgbdImage& image) {
  if (image.gray == nullptr || image.depth_m == nullptr) core::ThrowInvalid("invalid_rgbd_frame", "a null image");
  Impl& s = *impl_;
  TrackResult result;
  const Features f = s.Extract(image);
  result.features = static_cast<int>(f.keypoints.size());
  int with_depth = 0;
  for (const uint8_t d : f.has_depth) with_depth += d;

  if (s.keyframes.empty()) {
    if (with_depth < s.options.min_inliers) return result;  // kLost: nothing to start a map from
    s.AddKeyframe(f, image.stamp_ns, s.T_initial);
    s.T_last = s.T_initial;
    s.have_last = true;
    s.anchors.push_back({frame_id, image.stamp_ns, 0, Eigen::Isometry3d::Identity()});
    result.state = TrackingState::kInitialised;
    result.T_world_camera = s.T_initial;
    result.keyframe = true;
    result.inliers = with_depth;
    return result;
  }

  Eigen::Isometry3d T = s.T_last;
  int inliers = 0;
  bool relocalised = false;
  if (!s.lost) {
    // Constant velocity prediction, matched by projection; a wider window if that finds too few.
    const Eigen::Isometry3d predicted = s.T_last * s.velocity;
    for (const double radius : {s.options.search_radius_px, 3 * s.options.search_radius_px}) {
      const std::vector<Match> matches = s.MatchByProjection(f, predicted, radius);
      result.matches = static_cast<int>(matches.size());
      T = predicted;
      inliers = s.SolvePose(f, matches, T, /*use_guess=*/true);
      if (inliers >= s.options.min_inliers) break;
    }
    if (inliers < s.options.min_inliers) {
      // Against the reference keyframe by descriptor alone (a fast turn the prediction missed).
      const std::vector<Match> matches = s.MatchAgainstKeyframe(f, s.keyframes[s.reference], true);
      result.matches = static_cast<int>(matches.size());
      T = s.T_last;
      inliers = s.SolvePose(f, matches, T, /*use_guess=*/false);
    }
    // Guided by the pose found, match by projection again: a coarse pose from few descriptor matches
    // (a fast motion) becomes one from all the points in view.
    for (int pass = 0; pass < 2 && inliers >= std::min(12, s.options.min_inliers); ++pass) {
      Eigen::Isometry3d guided = T;
      const std::vector<Match> matches = s.MatchByProjection(f, guided, s.options.search_radius_px);
      const int n = s.SolvePose(f, matches, guided, /*use_guess=*/true);
      if (n <= inliers) break;
      inliers = n;
      T = guided;
      result.matches = static_cast<int>(matches.size());
    }
    if (inliers >= s.options.min_inliers && (T.translation() - s.T_last.translation()).norm() > s.options.max_frame_motion_m) {
      inliers = 0;  // a jump no camera makes between frames: a wrong solution
    }
    if (inliers >= s.options.min_inliers && inliers < s.options.min_inlier_fraction * result.matches) {
      // The frame's final matches (by projection at its pose, unless the guided pass found no more
      // inliers than the descriptor matches against the reference) fit a right pose: at least 73 % are
      // inliers on the simulated sequences, 50 % on a real TUM fr2/desk pair some cm apart, 19 % at the
      // one wrong pose seen (a 17 cm, 12 degree jump on the slow loop with solvePnPRefineLM, no BA).
      inliers = 0;
    }
  }
  if (s.lost || inliers < s.options.min_inliers) {
    // Relocalise against the keyframes that look most alike.
    inliers = 0;
    const WordCounts words = s.bow.Words(f.descriptors.data, static_cast<size_t>(f.descriptors.rows));
    for (const auto& [score, k] : s.bow.Query(words, s.keyframes.size(), 0.0, 5)) {
      const std::vector<Match> matches = s.MatchAgainstKeyframe(f, s.keyframes[k], true);
      Eigen::Isometry3d candidate = s.keyframes[k].T_world_camera;
      const int n = s.SolvePose(f, matches, candidate, /*use_guess=*/false);
      if (n >= s.options.loop_min_inliers && n > inliers) {
        inliers = n;
        T = candidate;
        s.reference = k;
        s.reference_points = static_cast<int>(s.keyframes[k].points_camera.size());
      }
    }
    if (inliers == 0) {
      s.lost = true;
      result.state = TrackingState::kLost;
      return result;
    }
    relocalised = s.lost;
    s.lost = false;
    s.velocity = Eigen::Isometry3d::Identity();
  }
  if (!relocalised) s.velocity = s.T_last.inverse() * T;
  s.T_last = T;
  result.inliers = inliers;
  result.state = relocalised ? TrackingState::kRelocalised : TrackingState::kTracked;

  // A keyframe after enough motion from the reference, or when its points are fading from view.
  const Keyframe& ref = s.keyframes[s.reference];
  const Eigen::Isometry3d from_ref = ref.T_world_camera.inverse() * T;
  const bool moved = from_ref.translation().norm() > s.options.keyframe_translation_m ||
                     RotationAngle(from_ref) > s.options.keyframe_rotation_rad;
  const bool fading = inliers < s.options.keyframe_min_tracked_fraction * s.reference_points;
  if ((moved || fading) && s.keyframes.size() < s.options.max_keyframes && with_depth >= s.options.min_inliers) {
    s.AddKeyframe(f, image.stamp_ns, T);
    result.keyframe = true;
    result.loop_closed = s.CloseLoop();
    T = s.T_last;
  }
  s.anchors.push_back({frame_id, image.stamp_ns, s.reference, s.keyframes[s.reference].T_world_camera.inverse() * T});
  result.T_world_camera = T;
  return result;
}

std::vector<FramePose> RgbdSlam::FramePoses() const {
  std::vector<FramePose> out;
  out.reserve(impl_->anchors.size());
  for (const Anchor& a : impl_->anchors) {
    out.push_back({a.frame_id, a.stamp_ns, impl_->keyframes[a.keyframe].T_world_camera * a.T_keyframe_camera});
  }
  return out;
}

std::vector<Eigen::Isometry3d> RgbdSlam::KeyframePoses() const {
  std::vector<Eigen::Isometry3d> out;
  for (const Keyframe& k : impl_->keyframes) out.push_back(k.T_world_camera);
  return out;
}

size_t RgbdSlam::keyframes() const { return impl_->keyframes.size(); }
size_t RgbdSlam::loops_closed() const { return impl_->loops; }

size_t RgbdSlam::MemoryBytes() const {
  size_t bytes = impl_->anchors.capacity() * sizeof(Anchor) + impl_->bow.MemoryBytes();
  for (const Keyframe& k : impl_->keyframes) {
    bytes += sizeof(Keyframe) + k.descriptors.total() + k.pixels.capacity() * sizeof(cv::Point2f) +
             k.points_camera.capacity() * sizeof(Eigen::Vector3d) + k.octaves.capacity();
  }
  return bytes;
}

}  // namespace mapfuse::vslam
