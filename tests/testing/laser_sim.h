// A planar laser in a world of line segments, for the RBPF tests: exact ranges from a known pose.
#pragma once

#include <cmath>
#include <limits>
#include <numbers>
#include <vector>

#include "mapfuse/core/sensor.h"
#include "mapfuse/rbpf/pose2.h"

namespace mapfuse::testing {

struct Segment {
  double x0, y0, x1, y1;
};

/// A 10 x 6 m room with a short inner wall, two boxes and a pillar: enough structure in x, y and theta.
inline std::vector<Segment> TestRoom() {
  std::vector<Segment> w = {
      {0, 0, 10, 0},        {10, 0, 10, 6},       {10, 6, 0, 6},        {0, 6, 0, 0},
      {4, 6, 4, 3.5},                                                                    // short inner wall
      {2, 1, 3, 1},         {3, 1, 3, 1.6},       {3, 1.6, 2, 1.6},     {2, 1.6, 2, 1},  // box
      {7, 3, 7.8, 2.2},     {7.8, 2.2, 8.4, 2.8}, {8.4, 2.8, 7.6, 3.6}, {7.6, 3.6, 7, 3},
      {5.5, 1.5, 5.8, 1.5}, {5.8, 1.5, 5.8, 1.8}, {5.8, 1.8, 5.5, 1.8}, {5.5, 1.8, 5.5, 1.5}};
  return w;
}

/// The scan a laser at T_map_laser sees: `beams` beams over 180 degrees from -90, ranges beyond
/// `range_max` reported as range_max (no return).
inline core::LaserScan SimulateScan(const std::vector<Segment>& world, const rbpf::Pose2& T_map_laser,
                                    int beams = 180, float range_max = 30.0f) {
  core::LaserScan scan;
  scan.angle_min = static_cast<float>(-std::numbers::pi / 2);
  scan.angle_increment = static_cast<float>(std::numbers::pi / beams);
  scan.range_min = 0.0f;
  scan.range_max = range_max;
  for (int i = 0; i < beams; ++i) {
    const double a = T_map_laser.theta_rad + scan.angle_min + i * static_cast<double>(scan.angle_increment);
    const double dx = std::cos(a), dy = std::sin(a);
    double best = std::numeric_limits<double>::infinity();
    for (const Segment& s : world) {
      const double ex = s.x1 - s.x0, ey = s.y1 - s.y0;
      const double den = dx * ey - dy * ex;
      if (std::abs(den) < 1e-12) continue;
      const double qx = s.x0 - T_map_laser.x_m, qy = s.y0 - T_map_laser.y_m;
      const double t = (qx * ey - qy * ex) / den;  // along the beam
      const double u = (qx * dy - qy * dx) / den;  // along the segment
      if (t > 0 && u >= 0 && u <= 1) best = std::min(best, t);
    }
    scan.ranges.push_back(best < range_max ? static_cast<float>(best) : range_max);
  }
  return scan;
}

}  // namespace mapfuse::testing
