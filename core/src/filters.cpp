#include "mapfuse/core/filters.h"

#include <pcl/common/centroid.h>
#include <pcl/common/eigen.h>
#include <pcl/filters/statistical_outlier_removal.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#include <pcl/search/kdtree.h>
#include <pcl/surface/mls.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <boost/sort/spreadsort/integer_sort.hpp>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <exception>
#include <functional>
#include <iterator>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "mapfuse/core/error.h"
#include "mapfuse/core/occupancy_map.h"

namespace mapfuse::core {
namespace {

using Cloud = pcl::PointCloud<pcl::PointXYZ>;

constexpr int kMaxMeanK = 1000;
constexpr double kMinLeafM = 0.001;
constexpr double kMaxLeafM = 10.0;
constexpr double kMaxSearchRadiusM = 5.0;
constexpr double kMaxUpsamplingRatio = 20.0;  ///< radius / step; bounds the samples per input point
// Below this many cells (and cell indices) pcl::VoxelGrid's int arithmetic is safe. PCL's own limit is
// 2^31 - 1 cells; the margin covers float rounding in its extent computation.
constexpr double kPclVoxelSafeLimit = 1073741824.0;  // 2^30
// SOR without a voxel grid first: the grid's cell is sized for about this many points a cell.
constexpr double kSorPointsPerCell = 1.5;
// SOR reads the block of cells within this many of a point's cell first.
constexpr int kSorBlock = 2;
// MLS cells are search_radius_m / 2 times 1 + this, so that the reach of a radius search (the radius
// plus rounding slack) stays within 2 cells of the query's cell.
constexpr double kMlsCellSlack = 1e-5;

std::string Num(double v) { return std::to_string(v); }

[[noreturn]] void Fail(const std::string& field, const std::string& rule, double value) {
  ThrowInvalid("invalid_filters", "filters." + field + " must be " + rule + " (got " + Num(value) + ")");
}

bool Finite(const Eigen::Vector3f& p) {
  return std::isfinite(p.x()) && std::isfinite(p.y()) && std::isfinite(p.z());
}

Cloud::Ptr ToPcl(const Points3f& points) {
  auto cloud = std::make_shared<Cloud>();
  cloud->reserve(points.size());
  for (const Eigen::Vector3f& p : points) {
    if (Finite(p)) cloud->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  }
  cloud->is_dense = true;
  return cloud;
}

Points3f FromPcl(const Cloud& cloud) {
  Points3f points;
  points.reserve(cloud.size());
  for (const pcl::PointXYZ& p : cloud) points.emplace_back(p.x, p.y, p.z);
  return points;
}

// Runs body(begin, end) over [0, n) in chunks of `chunk` points on FusionThreads() threads (this one
// among them), chunks handed out in order as threads free up; the first exception is rethrown after
// the joins.
void ParallelChunks(size_t n, size_t chunk, const std::function<void(size_t, size_t)>& body) {
  const size_t chunks = (n + chunk - 1) / chunk;
  const size_t threads = std::min(FusionThreads(), chunks);
  if (threads <= 1) {
    for (size_t b = 0; b < n; b += chunk) body(b, std::min(n, b + chunk));
    return;
  }
  std::atomic<size_t> next{0};
  std::vector<std::exception_ptr> failures(threads);
  auto run = [&](size_t t) {
    try {
      for (size_t c = next++; c < chunks; c = next++) body(c * chunk, std::min(n, (c + 1) * chunk));
    } catch (...) {
      failures[t] = std::current_exception();
      next = chunks;  // the others stop at their next chunk
    }
  };
  std::vector<std::thread> helpers;
  for (size_t t = 1; t < threads; ++t) helpers.emplace_back(run, t);
  run(0);
  for (auto& h : helpers) h.join();
  for (const auto& f : failures)
    if (f) std::rethrow_exception(f);
}

// The squared distance as FLANN's L2_Simple<float> computes it (PCL's k-d tree): float differences,
// squares added in x, y, z order. Neighbour sets and SOR's statistics come out bit for bit PCL's.
inline float FlannSqDist(const pcl::PointXYZ& a, const pcl::PointXYZ& b) {
  const float dx = a.x - b.x, dy = a.y - b.y, dz = a.z - b.z;
  float d = dx * dx;
  d += dy * dy;
  d += dz * dz;
  return d;
}

// Keeps sq[0..count) as the k smallest distances offered so far, ascending (count grows up to k):
// what a k-nearest search keeps, with FLANN's order for equal distances (a new one goes after them).
inline void OfferNearest(float d, int k, float* sq, int& count) {
  int j;
  if (count < k) {
    j = count++;
  } else if (d < sq[k - 1]) {
    j = k - 1;
  } else {
    return;
  }
  for (; j > 0 && sq[j - 1] > d; --j) sq[j] = sq[j - 1];
  sq[j] = d;
}

// A cloud's points binned in cubes of edge cell_m (index floor(coordinate / cell_m) in double), sorted
// by cell z, y, x, with a dense table of where each (y, z) row of cells starts: exact k-nearest and
// radius queries that read only the cells that can matter, instead of a k-d tree. Built once per
// frame and stage; const queries are thread safe.
class CellGrid {
 public:
  /// Bins `cloud` (kept by reference: it must outlive the grid). nullopt when a cell index would
  /// pass 2^21 or the row table 2^22 rows (a cloud spread far for its cell size): callers then use
  /// PCL's k-d tree.
  static std::optional<CellGrid> Build(const Cloud& cloud, double cell_m) {
    CellGrid g;
    g.cloud_ = &cloud;
    g.cell_m_ = cell_m;
    const size_t n = cloud.size();
    g.cell_of_.resize(n);
    double lo[3] = {std::numeric_limits<double>::max(), std::numeric_limits<double>::max(),
                    std::numeric_limits<double>::max()};
    double hi[3] = {std::numeric_limits<double>::lowest(), std::numeric_limits<double>::lowest(),
                    std::numeric_limits<double>::lowest()};
    std::vector<std::array<double, 3>> cells(n);
    for (size_t i = 0; i < n; ++i) {
      const float* p = cloud[i].data;
      for (int a = 0; a < 3; ++a) {
        cells[i][a] = std::floor(static_cast<double>(p[a]) / cell_m);
        lo[a] = std::min(lo[a], cells[i][a]);
        hi[a] = std::max(hi[a], cells[i][a]);
      }
    }
    for (int a = 0; a < 3; ++a) {
      if (!(hi[a] - lo[a] < kMaxGridCellIndex)) return std::nullopt;
      g.base_[a] = lo[a];
      g.dim_[a] = static_cast<int32_t>(hi[a] - lo[a]) + 1;
    }
    const size_t rows = static_cast<size_t>(g.dim_[1]) * static_cast<size_t>(g.dim_[2]);
    if (rows > kMaxGridRows) return std::nullopt;
    std::vector<uint32_t> row_of(n);
    g.row_begin_.assign(rows + 1, 0);
    for (size_t i = 0; i < n; ++i) {
      for (int a = 0; a < 3; ++a) g.cell_of_[i][a] = static_cast<int32_t>(cells[i][a] - g.base_[a]);
      row_of[i] = static_cast<uint32_t>(g.cell_of_[i][2] * g.dim_[1] + g.cell_of_[i][1]);
      ++g.row_begin_[row_of[i] + 1];
    }
    for (size_t r = 0; r < rows; ++r) g.row_begin_[r + 1] += g.row_begin_[r];
    g.sorted_.resize(n);
    std::vector<uint32_t> fill(g.row_begin_.begin(), g.row_begin_.end() - 1);
    for (size_t i = 0; i < n; ++i) {
      g.sorted_[fill[row_of[i]]++] = Entry{cloud[i], g.cell_of_[i][0], static_cast<uint32_t>(i)};
    }
    for (size_t r = 0; r < rows; ++r) {  // counting sort kept input order: sort each row by x cell
      const auto first = g.sorted_.begin() + g.row_begin_[r], last = g.sorted_.begin() + g.row_begin_[r + 1];
      if (last - first > 1) {
        std::sort(first, last, [](const Entry& a, const Entry& b) {
          return a.cx != b.cx ? a.cx < b.cx : a.index < b.index;
        });
      }
    }
    return g;
  }

  /// A point of the cloud as the grid holds it.
  struct Entry {
    pcl::PointXYZ p;
    int32_t cx;      ///< x cell (relative to the lowest)
    uint32_t index;  ///< in the cloud
  };

  /// Double rounding in the cell index puts a point at most this far outside its cell.
  static constexpr double kGridMarginM = 1e-9;
  /// Relative error bound of FLANN's float squared distance (3 differences, 3 squares, 2 sums), with room.
  static constexpr double kFloatDistanceSlack = 1e-6;

  /// For every point q, one row of cells after another: worker.Start(q), worker.Visit(e) for each
  /// point e in the block of cells within `b` of q's cell (q itself among them), worker.Finish(q);
  /// a row of the block is skipped when worker.WantsRow(gap_sq) is false, gap_sq being a lower bound
  /// of the squared distance from q to any point in it.
  /// Each row's neighbour rows are found once and walked with a moving window as q advances along x,
  /// so a query costs its neighbours, not its cell lookups. Rows are shared out over the fusion
  /// threads, each chunk of rows with its own worker from make_worker(): the workers' callbacks run
  /// concurrently, each query on one thread.
  template <typename MakeWorker>
  void ForEachBlock(int b, const MakeWorker& make_worker) const {
    const size_t rows = row_begin_.size() - 1;
    // The block's rows, nearest first (so that a k-nearest search has its k-th distance small before
    // it reaches the outer rows and can skip them).
    std::vector<std::pair<int32_t, int32_t>> offsets;
    for (int32_t dz = -b; dz <= b; ++dz)
      for (int32_t dy = -b; dy <= b; ++dy) offsets.emplace_back(dy, dz);
    std::stable_sort(offsets.begin(), offsets.end(), [](const auto& l, const auto& r) {
      return l.first * l.first + l.second * l.second < r.first * r.first + r.second * r.second;
    });
    ParallelChunks(rows, kRowsPerChunk, [&](size_t first_row, size_t last_row) {
      auto worker = make_worker();
      std::vector<Window> windows(offsets.size());
      for (size_t row = first_row; row < last_row; ++row) {
        if (row_begin_[row] == row_begin_[row + 1]) continue;
        const int32_t y = static_cast<int32_t>(row % static_cast<size_t>(dim_[1]));
        const int32_t z = static_cast<int32_t>(row / static_cast<size_t>(dim_[1]));
        size_t m = 0;
        for (const auto& [dy, dz] : offsets) {
          const int32_t yy = y + dy, zz = z + dz;
          if (yy < 0 || yy >= dim_[1] || zz < 0 || zz >= dim_[2]) continue;
          const size_t r = static_cast<size_t>(zz) * static_cast<size_t>(dim_[1]) + static_cast<size_t>(yy);
          if (row_begin_[r] == row_begin_[r + 1]) continue;
          Window& w = windows[m++];
          w.lo = sorted_.data() + row_begin_[r];
          w.hi = sorted_.data() + row_begin_[r + 1];
          // The row's slab in y and z, for the gap from a query to it.
          w.dy = dy;
          w.dz = dz;
          w.y_lo = (base_[1] + yy) * cell_m_;
          w.z_lo = (base_[2] + zz) * cell_m_;
        }
        for (uint32_t qi = row_begin_[row]; qi < row_begin_[row + 1]; ++qi) {
          const Entry& q = sorted_[qi];
          worker.Start(q);
          for (size_t j = 0; j < m; ++j) {
            Window& w = windows[j];
            while (w.lo != w.hi && w.lo->cx < q.cx - b) ++w.lo;
            double gap_sq = 0.0;
            if (w.dy != 0 || w.dz != 0) {
              const double gy = w.dy > 0 ? w.y_lo - q.p.y : w.dy < 0 ? q.p.y - (w.y_lo + cell_m_) : 0.0;
              const double gz = w.dz > 0 ? w.z_lo - q.p.z : w.dz < 0 ? q.p.z - (w.z_lo + cell_m_) : 0.0;
              const double sy = std::max(gy - kGridMarginM, 0.0), sz = std::max(gz - kGridMarginM, 0.0);
              gap_sq = sy * sy + sz * sz;
            }
            if (!worker.WantsRow(gap_sq)) continue;
            for (const Entry* e = w.lo; e != w.hi && e->cx <= q.cx + b; ++e) worker.Visit(*e);
          }
          worker.Finish(q);
        }
      }
    });
  }

  /// How far from cloud point i every point lies that is outside the block of cells within r of its
  /// cell (infinity when the block holds the whole grid), less the rounding margin.
  [[nodiscard]] double UnreadBound(size_t i, int r) const {
    const pcl::PointXYZ& p = (*cloud_)[i];
    const std::array<int32_t, 3>& c = cell_of_[i];
    double bound = std::numeric_limits<double>::infinity();
    for (int a = 0; a < 3; ++a) {
      const double x = p.data[a];
      if (c[a] - r > 0) bound = std::min(bound, x - (base_[a] + c[a] - r) * cell_m_);
      if (c[a] + r < dim_[a] - 1) bound = std::min(bound, (base_[a] + c[a] + r + 1) * cell_m_ - x);
    }
    return bound - kGridMarginM;
  }

  /// True when k distances are known (`kth` the largest) and no point beyond `bound` can come closer:
  /// FLANN's float distance is within a few ulps of the true one, and the slack makes sure an unread
  /// point's cannot come out below the k-th (it could at most tie it, which changes no distance).
  [[nodiscard]] static bool Settled(int count, int k, float kth, double bound) {
    return count == k && bound > 0.0 &&
           static_cast<double>(kth) <= bound * bound * (1.0 - kFloatDistanceSlack);
  }

  /// True when the block of cells within b of cloud point i's cell holds every point within `reach`
  /// of it on each axis.
  [[nodiscard]] bool BlockHolds(size_t i, int b, double reach) const {
    const pcl::PointXYZ& p = (*cloud_)[i];
    const std::array<int32_t, 3>& c = cell_of_[i];
    for (int a = 0; a < 3; ++a) {
      const double lo = std::floor((p.data[a] - reach) / cell_m_) - base_[a];
      const double hi = std::floor((p.data[a] + reach) / cell_m_) - base_[a];
      if ((lo < c[a] - b && c[a] - b > 0) || (hi > c[a] + b && c[a] + b < dim_[a] - 1)) return false;
    }
    return true;
  }

  /// The k smallest FLANN squared distances from point i to the cloud's points (itself included, at
  /// 0), ascending, in sq[0, k): the distances PCL's nearestKSearch returns. k <= size(). The block of
  /// cells within `first_ring` of the point's cell is read first, then further rings until the k-th
  /// distance is closer than any cell not read yet. False (sq unspecified) when that takes more than
  /// kMaxRing rings (a point far from the others for the cell size: a k-d tree serves it better).
  [[nodiscard]] bool NearestSqDists(size_t i, int k, int first_ring, float* sq) const {
    const pcl::PointXYZ& p = (*cloud_)[i];
    const std::array<int32_t, 3>& c = cell_of_[i];
    int count = 0;
    auto visit = [&](const Entry& e) { OfferNearest(FlannSqDist(p, e.p), k, sq, count); };
    for (int r = first_ring;; ++r) {
      const int32_t zlo = std::max(c[2] - r, 0), zhi = std::min(c[2] + r, dim_[2] - 1);
      const int32_t ylo = std::max(c[1] - r, 0), yhi = std::min(c[1] + r, dim_[1] - 1);
      for (int32_t z = zlo; z <= zhi; ++z) {
        for (int32_t y = ylo; y <= yhi; ++y) {
          if (r == first_ring || std::abs(z - c[2]) == r || std::abs(y - c[1]) == r) {
            ScanRow(y, z, c[0] - r, c[0] + r, visit);  // the first block, or a face of the ring
          } else {
            ScanRow(y, z, c[0] - r, c[0] - r, visit);  // inside the ring's faces: only its two ends
            ScanRow(y, z, c[0] + r, c[0] + r, visit);
          }
        }
      }
      const double bound = UnreadBound(i, r);
      if (bound == std::numeric_limits<double>::infinity() || Settled(count, k, sq[k - 1], bound))
        return true;
      if (r >= kMaxRing) return false;
    }
  }

  /// The cloud indices of the points whose FLANN squared distance to point i is below radius_sq
  /// (PCL's radiusSearch with radius = sqrt(radius_sq)), ascending.
  void RadiusSearch(size_t i, float radius_sq, pcl::Indices& out) const {
    out.clear();
    const pcl::PointXYZ& p = (*cloud_)[i];
    // A point whose float distance is below radius_sq is truly within `reach` on every axis.
    const double reach =
        std::sqrt(static_cast<double>(radius_sq) * (1.0 + kFloatDistanceSlack)) + kGridMarginM;
    int32_t lo[3], hi[3];
    for (int a = 0; a < 3; ++a) {
      lo[a] =
          std::max<int32_t>(0, static_cast<int32_t>(std::floor((p.data[a] - reach) / cell_m_) - base_[a]));
      hi[a] = std::min<int32_t>(dim_[a] - 1,
                                static_cast<int32_t>(std::floor((p.data[a] + reach) / cell_m_) - base_[a]));
    }
    auto visit = [&](const Entry& e) {
      if (FlannSqDist(p, e.p) < radius_sq) out.push_back(static_cast<pcl::index_t>(e.index));
    };
    for (int32_t z = lo[2]; z <= hi[2]; ++z)
      for (int32_t y = lo[1]; y <= hi[1]; ++y) ScanRow(y, z, lo[0], hi[0], visit);
    std::sort(out.begin(), out.end());
  }

 private:
  // Cell indices are kept below this (relative to the lowest cell), the row table below kMaxGridRows.
  static constexpr double kMaxGridCellIndex = 2097152.0;  // 2^21
  static constexpr size_t kMaxGridRows = size_t{1} << 22;
  // NearestSqDists gives up past this ring ((2 r + 1)^2 rows a ring).
  static constexpr int kMaxRing = 8;
  // Rows of cells a thread takes at a time in ForEachBlock.
  static constexpr size_t kRowsPerChunk = 64;

  // A neighbour row in ForEachBlock: the part of it not yet left behind, and where it lies.
  struct Window {
    const Entry* lo;
    const Entry* hi;
    int32_t dy, dz;
    double y_lo, z_lo;
  };

  template <typename Visit>
  void ScanRow(int32_t y, int32_t z, int32_t xlo, int32_t xhi, Visit& visit) const {
    const size_t row = static_cast<size_t>(z) * static_cast<size_t>(dim_[1]) + static_cast<size_t>(y);
    auto it = sorted_.begin() + row_begin_[row];
    const auto last = sorted_.begin() + row_begin_[row + 1];
    if (it == last) return;
    if (last - it > 8) {
      it = std::lower_bound(it, last, xlo, [](const Entry& e, int32_t x) { return e.cx < x; });
    } else {
      while (it != last && it->cx < xlo) ++it;
    }
    for (; it != last && it->cx <= xhi; ++it) visit(*it);
  }

  const Cloud* cloud_ = nullptr;  // the caller's, outliving the grid
  double cell_m_ = 0.0;
  double base_[3] = {0, 0, 0};
  int32_t dim_[3] = {0, 0, 0};
  std::vector<uint32_t> row_begin_;              // by row z * dim_y + y; one past the last row at the end
  std::vector<Entry> sorted_;                    // the points by row, then x cell, then index
  std::vector<std::array<int32_t, 3>> cell_of_;  // by cloud index
};

// ---- PCL's own classes: the reference (ApplyCloudFiltersWithPcl) and the fallbacks ----

// PCL asks its k-d tree for mean_k + 1 neighbours and then reads mean_k + 1 distances even when the
// tree returned fewer (a cloud of <= mean_k points): past the vector's size, where stale zeros happen to
// sit. Clamp k so that every read is real.
int ClampedMeanK(const Cloud& cloud, int mean_k) {
  return std::min<int>(mean_k, static_cast<int>(cloud.size()) - 1);
}

Cloud::Ptr PclStatisticalOutliers(const Cloud::Ptr& cloud, const FilterOptions::StatisticalOutlier& o) {
  pcl::StatisticalOutlierRemoval<pcl::PointXYZ> sor;
  sor.setInputCloud(cloud);
  sor.setMeanK(ClampedMeanK(*cloud, o.mean_k));
  sor.setStddevMulThresh(o.stddev_mul);
  auto out = std::make_shared<Cloud>();
  sor.filter(*out);
  return out;
}

// True when pcl::VoxelGrid computes its cell indices without int overflow for this cloud: its
// dx * dy * dz cell count must fit in int32 (else it warns and returns the input unfiltered) and so
// must floor(coordinate / leaf) (else its int casts overflow silently).
bool PclVoxelGridIsSafe(const Cloud& cloud, float inverse_leaf) {
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
  Eigen::Vector3f hi = Eigen::Vector3f::Constant(std::numeric_limits<float>::lowest());
  for (const pcl::PointXYZ& p : cloud) {
    lo = lo.cwiseMin(p.getVector3fMap());
    hi = hi.cwiseMax(p.getVector3fMap());
  }
  double cells = 1.0;
  for (int a = 0; a < 3; ++a) {
    const double lo_cell = std::floor(lo[a] * inverse_leaf);
    const double hi_cell = std::floor(hi[a] * inverse_leaf);
    if (!(std::abs(lo_cell) < kPclVoxelSafeLimit && std::abs(hi_cell) < kPclVoxelSafeLimit)) return false;
    const double pcl_extent = static_cast<double>((hi[a] - lo[a]) * inverse_leaf) + 1.0;
    cells *= std::max(hi_cell - lo_cell + 1.0, pcl_extent);
  }
  return cells < kPclVoxelSafeLimit;
}

Cloud::Ptr PclVoxelGrid(const Cloud::Ptr& cloud, const FilterOptions::VoxelGrid& o) {
  const float leaf = static_cast<float>(o.leaf_size_m);
  if (!PclVoxelGridIsSafe(*cloud, 1.0f / leaf)) return ToPcl(VoxelCentroids(FromPcl(*cloud), o.leaf_size_m));
  pcl::VoxelGrid<pcl::PointXYZ> grid;
  grid.setInputCloud(cloud);
  grid.setLeafSize(leaf, leaf, leaf);
  auto out = std::make_shared<Cloud>();
  grid.filter(*out);
  return out;
}

Cloud::Ptr PclMovingLeastSquares(const Cloud::Ptr& cloud, const FilterOptions::Mls& o) {
  pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ> mls;
  mls.setInputCloud(cloud);
  mls.setComputeNormals(false);
  mls.setPolynomialOrder(2);
  mls.setNumberOfThreads(static_cast<unsigned>(FusionThreads()));  // OpenMP in PCL: the frame's points split
  mls.setSearchRadius(o.search_radius_m);  // also sets the Gaussian weight's parameter to radius^2
  if (o.upsampling_radius_m > 0.0) {
    mls.setUpsamplingMethod(pcl::MovingLeastSquares<pcl::PointXYZ, pcl::PointXYZ>::SAMPLE_LOCAL_PLANE);
    mls.setUpsamplingRadius(o.upsampling_radius_m);
    mls.setUpsamplingStepSize(o.upsampling_step_m);
  }
  auto out = std::make_shared<Cloud>();
  mls.process(*out);
  return out;
}

// ---- the fast path: PCL's arithmetic, neighbours from a CellGrid, points split over the fusion threads ----

// pcl::VoxelGrid's (cell index, point index) pair (cloud_point_index_idx in its voxel_grid.hpp): the same
// layout and order, so that boost's spreadsort arranges it as it does PCL's.
struct CellPoint {
  unsigned int idx;
  unsigned int cloud_point_index;
  bool operator<(const CellPoint& p) const { return idx < p.idx; }
};

// pcl::VoxelGrid<PointXYZ>::applyFilter of PCL 1.13, step for step (same float cell arithmetic, same
// cell index, the same boost spreadsort of (cell, point) pairs, so the same order of the points within
// a cell and the same float sums): its output bit for bit. Only the index pass and the centroid pass
// run on several threads. The caller has checked PclVoxelGridIsSafe.
Cloud::Ptr VoxelGridLikePcl(const Cloud& cloud, float leaf) {
  const float inverse_leaf = 1.0f / leaf;  // PCL: Array4f::Ones() / leaf_size_
  Eigen::Array3f lo = Eigen::Array3f::Constant(std::numeric_limits<float>::max());
  Eigen::Array3f hi = Eigen::Array3f::Constant(std::numeric_limits<float>::lowest());
  for (const pcl::PointXYZ& p : cloud) {
    lo = lo.min(p.getArray3fMap());
    hi = hi.max(p.getArray3fMap());
  }
  int min_b[3], div_b[3];
  for (int a = 0; a < 3; ++a) {
    min_b[a] = static_cast<int>(std::floor(lo[a] * inverse_leaf));
    div_b[a] = static_cast<int>(std::floor(hi[a] * inverse_leaf)) - min_b[a] + 1;
  }
  const int divb_mul[3] = {1, div_b[0], div_b[0] * div_b[1]};
  std::vector<CellPoint> index_vector(cloud.size());
  ParallelChunks(cloud.size(), 16384, [&](size_t begin, size_t end) {
    for (size_t i = begin; i < end; ++i) {
      const pcl::PointXYZ& p = cloud[i];
      const int ijk0 = static_cast<int>(std::floor(p.x * inverse_leaf) - static_cast<float>(min_b[0]));
      const int ijk1 = static_cast<int>(std::floor(p.y * inverse_leaf) - static_cast<float>(min_b[1]));
      const int ijk2 = static_cast<int>(std::floor(p.z * inverse_leaf) - static_cast<float>(min_b[2]));
      const int idx = ijk0 * divb_mul[0] + ijk1 * divb_mul[1] + ijk2 * divb_mul[2];
      index_vector[i] = CellPoint{static_cast<unsigned int>(idx), static_cast<unsigned int>(i)};
    }
  });
  auto rightshift = [](const CellPoint& x, const unsigned offset) { return x.idx >> offset; };
  boost::sort::spreadsort::integer_sort(index_vector.begin(), index_vector.end(), rightshift);
  std::vector<uint32_t> first;  // where each cell's run starts in index_vector
  first.reserve(index_vector.size() / 4 + 1);
  for (size_t i = 0; i < index_vector.size(); ++i) {
    if (i == 0 || index_vector[i].idx != index_vector[i - 1].idx) first.push_back(static_cast<uint32_t>(i));
  }
  first.push_back(static_cast<uint32_t>(index_vector.size()));
  auto out = std::make_shared<Cloud>();
  out->resize(first.size() - 1);
  ParallelChunks(out->size(), 4096, [&](size_t begin, size_t end) {
    for (size_t c = begin; c < end; ++c) {
      Eigen::Vector3f sum = Eigen::Vector3f::Zero();  // pcl::detail::AccumulatorXYZ: float sums
      for (uint32_t li = first[c]; li < first[c + 1]; ++li) {
        sum += cloud[index_vector[li].cloud_point_index].getVector3fMap();
      }
      (*out)[c].getVector3fMap() = sum / static_cast<float>(first[c + 1] - first[c]);
    }
  });
  out->is_dense = true;
  return out;
}

// A grid cell size for a cloud of unknown spacing (SOR without a voxel grid first): about
// `points_per_cell` points in each occupied cell, assuming the points sample surfaces (a cell's count
// grows with its area). Only the speed of the queries depends on it, never their answers.
double SurfaceCellSize(const Cloud& cloud, double points_per_cell) {
  Eigen::Vector3d lo = Eigen::Vector3d::Constant(std::numeric_limits<double>::max()), hi = -lo;
  for (const pcl::PointXYZ& p : cloud) {
    lo = lo.cwiseMin(p.getVector3fMap().cast<double>());
    hi = hi.cwiseMax(p.getVector3fMap().cast<double>());
  }
  Eigen::Vector3d extent = (hi - lo).cwiseMax(1e-6);
  std::sort(extent.data(), extent.data() + 3);
  // A first guess as if the points covered the box's largest face evenly.
  double cell = std::sqrt(extent[1] * extent[2] / static_cast<double>(cloud.size()));
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<uint64_t> keys(cloud.size());
    for (size_t i = 0; i < cloud.size(); ++i) {
      const Eigen::Vector3d c = ((cloud[i].getVector3fMap().cast<double>() - lo) / cell).array().floor();
      keys[i] = (static_cast<uint64_t>(c.z()) << 42) ^ (static_cast<uint64_t>(c.y()) << 21) ^
                static_cast<uint64_t>(c.x());
    }
    std::sort(keys.begin(), keys.end());
    const size_t occupied = static_cast<size_t>(std::unique(keys.begin(), keys.end()) - keys.begin());
    const double per_cell = static_cast<double>(cloud.size()) / static_cast<double>(occupied);
    cell *= std::clamp(std::sqrt(points_per_cell / per_cell), 1.0 / 16, 16.0);
  }
  return cell;
}

// FLANN keeps fewer than this many nearest neighbours in a sorted list and more in an unsorted heap
// (KNN_HEAP_THRESHOLD); SOR sums their distances in the order FLANN returns them.
constexpr int kFlannHeapThreshold = 250;

// PCL's own k-d tree (SOR's: unsorted results, though FLANN keeps fewer than 250 sorted anyway) for
// the points far from all others for the cell size, built on first need. Thread safe.
class FarSearch {
 public:
  explicit FarSearch(const Cloud::Ptr& cloud) : cloud_(cloud) {}
  void NearestSqDists(size_t i, int k, float* sq) {
    std::call_once(once_, [&] { tree_.setInputCloud(cloud_); });
    pcl::Indices indices(static_cast<size_t>(k));
    std::vector<float> sq_dists(static_cast<size_t>(k));
    tree_.nearestKSearch(static_cast<pcl::index_t>(i), k, indices, sq_dists);
    std::copy(sq_dists.begin(), sq_dists.end(), sq);
  }

 private:
  const Cloud::Ptr& cloud_;
  std::once_flag once_;
  pcl::search::KdTree<pcl::PointXYZ> tree_{false};
};

// One SOR query on a CellGrid's block walk (ForEachBlock): the k smallest FLANN squared distances
// seen, then PCL's mean distance to the k - 1 nearest other points.
struct SorQuery {
  int k = 0;  // neighbours wanted, the point itself included
  std::array<float, kFlannHeapThreshold> sq{};
  int count = 0;

  void Offer(float d) { OfferNearest(d, k, sq.data(), count); }
  bool WantsRow(double gap_sq) const {
    // A row farther than sqrt(k-th / (1 - slack)) cannot hold a point closer than the k-th.
    return count < k || static_cast<double>(sq[k - 1]) > gap_sq * (1.0 - CellGrid::kFloatDistanceSlack);
  }
  // After the block within kSorBlock of point i's cell was offered: reads further out if the k-th is
  // not settled, and returns PCL's mean distance (j = 0 is the point itself).
  float MeanDistance(const CellGrid& grid, FarSearch& far, size_t i) {
    const double bound = grid.UnreadBound(i, kSorBlock);
    if (bound != std::numeric_limits<double>::infinity() && !CellGrid::Settled(count, k, sq[k - 1], bound)) {
      if (!grid.NearestSqDists(i, k, kSorBlock + 1, sq.data())) far.NearestSqDists(i, k, sq.data());
    }
    double dist_sum = 0.0;
    for (int j = 1; j < k; ++j) dist_sum += std::sqrt(static_cast<double>(sq[j]));
    return static_cast<float>(dist_sum / (k - 1));
  }
};

// pcl::StatisticalOutlierRemoval's verdict from the mean distances, bit for bit: 1 = kept.
std::vector<uint8_t> SorKept(const std::vector<float>& distances, double stddev_mul) {
  double sum = 0, sq_sum = 0;
  for (const float distance : distances) {
    sum += distance;
    sq_sum += distance * distance;  // a float product, as in PCL
  }
  const double valid = static_cast<double>(distances.size());
  const double mean = sum / valid;
  const double variance = (sq_sum - sum * sum / valid) / (valid - 1);
  const double threshold = mean + stddev_mul * std::sqrt(variance);
  std::vector<uint8_t> kept(distances.size());
  for (size_t i = 0; i < distances.size(); ++i) kept[i] = !(distances[i] > threshold);
  return kept;
}

Cloud::Ptr KeptPoints(const Cloud& cloud, const std::vector<uint8_t>& kept) {
  auto out = std::make_shared<Cloud>();
  out->reserve(cloud.size());
  for (size_t i = 0; i < cloud.size(); ++i) {
    if (kept[i]) out->push_back(cloud[i]);
  }
  out->is_dense = true;
  return out;
}

// pcl::StatisticalOutlierRemoval's statistics, bit for bit, over exact k-nearest distances from a
// CellGrid of cells `cell_m`: the same points are kept. Each point's neighbours come from the block of
// cells within kSorBlock of its own (enough when the k-th neighbour is closer than the block's faces,
// as after a voxel grid of leaf cell_m), else from growing rings.
Cloud::Ptr StatisticalOutliers(const Cloud::Ptr& cloud, const FilterOptions::StatisticalOutlier& o,
                               double cell_m) {
  if (cloud->size() < 3) return cloud;  // no spread to judge
  const int k = ClampedMeanK(*cloud, o.mean_k);
  if (k + 1 > kFlannHeapThreshold) return PclStatisticalOutliers(cloud, o);
  const std::optional<CellGrid> grid = CellGrid::Build(*cloud, cell_m);
  if (!grid) return PclStatisticalOutliers(cloud, o);
  std::vector<float> distances(cloud->size());
  FarSearch far(cloud);
  struct Worker {
    const CellGrid& grid;
    FarSearch& far;
    float* distances;
    SorQuery sor;
    const pcl::PointXYZ* q = nullptr;
    void Start(const CellGrid::Entry& e) {
      sor.count = 0;
      q = &e.p;
    }
    bool WantsRow(double gap_sq) const { return sor.WantsRow(gap_sq); }
    void Visit(const CellGrid::Entry& e) { sor.Offer(FlannSqDist(*q, e.p)); }
    void Finish(const CellGrid::Entry& e) { distances[e.index] = sor.MeanDistance(grid, far, e.index); }
  };
  grid->ForEachBlock(kSorBlock, [&] { return Worker{*grid, far, distances.data(), SorQuery{k + 1}}; });
  return KeptPoints(*cloud, SorKept(distances, o.stddev_mul));
}

// pcl::MLSResult::computeMLSSurface (PCL 1.13) for a polynomial of order 2, into `fit`: the same steps
// with PCL's centroid, covariance and eigen33 arithmetic, and the polynomial's weighted normal equations
// summed point by point in fixed-size matrices where PCL multiplies dynamic ones (P W P^T); so the
// coefficients agree with PCL's to rounding, at a fraction of the cost (no allocation, no
// std::function per weight).
void FitMlsSurface(const Cloud& cloud, size_t index, const pcl::Indices& neighbours, double radius,
                   pcl::MLSResult& fit) {
  constexpr int kOrder = 2;
  constexpr int kCoefficients = (kOrder + 1) * (kOrder + 2) / 2;
  // pcl::compute3DCentroid and pcl::computeCovarianceMatrix (dense cloud), operation for operation,
  // in scalars: PCL's 4-vector `pt *= pt.x()` stalls on a store-to-load forward here.
  Eigen::Vector4d centroid = Eigen::Vector4d::Zero();
  for (const pcl::index_t ni : neighbours) {
    centroid[0] += cloud[ni].x;
    centroid[1] += cloud[ni].y;
    centroid[2] += cloud[ni].z;
  }
  centroid /= static_cast<double>(neighbours.size());
  centroid[3] = 1;
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  for (const pcl::index_t ni : neighbours) {
    const double x = cloud[ni].x - centroid[0], y = cloud[ni].y - centroid[1], z = cloud[ni].z - centroid[2];
    covariance(1, 1) += y * y;
    covariance(1, 2) += y * z;
    covariance(2, 2) += z * z;
    covariance(0, 0) += x * x;
    covariance(0, 1) += y * x;
    covariance(0, 2) += z * x;
  }
  covariance(1, 0) = covariance(0, 1);
  covariance(2, 0) = covariance(0, 2);
  covariance(2, 1) = covariance(1, 2);
  double eigen_value;
  Eigen::Vector3d eigen_vector;
  pcl::eigen33(covariance, eigen_value, eigen_vector);
  Eigen::Vector4d model(0, 0, 0, 0);
  model.head<3>() = eigen_vector;
  model[3] = -1 * model.dot(centroid);
  fit.query_point = cloud[index].getVector3fMap().cast<double>();
  if (!std::isfinite(eigen_vector[0]) || !std::isfinite(eigen_vector[1]) || !std::isfinite(eigen_vector[2])) {
    fit.valid = false;  // PCL keeps the input point
    fit.mean = fit.query_point;
    return;
  }
  fit.valid = true;
  const double distance = fit.query_point.dot(model.head<3>()) + model[3];
  fit.mean = fit.query_point - distance * model.head<3>();
  double curvature = covariance.trace();
  if (curvature != 0) curvature = std::abs(eigen_value / curvature);
  fit.curvature = static_cast<float>(curvature);
  fit.plane_normal = model.head<3>();
  fit.v_axis = fit.plane_normal.unitOrthogonal();
  fit.u_axis = fit.plane_normal.cross(fit.v_axis);
  fit.num_neighbors = static_cast<int>(neighbours.size());
  fit.order = kOrder;
  if (fit.num_neighbors < kCoefficients) return;
  using Vector6d = Eigen::Matrix<double, kCoefficients, 1>;
  Eigen::Matrix<double, kCoefficients, kCoefficients> normal_matrix =
      Eigen::Matrix<double, kCoefficients, kCoefficients>::Zero();
  Vector6d rhs = Vector6d::Zero();
  const double sq_radius = radius * radius;
  for (const pcl::index_t ni : neighbours) {
    Eigen::Vector3d de_meaned;
    de_meaned[0] = cloud[ni].x - fit.mean[0];
    de_meaned[1] = cloud[ni].y - fit.mean[1];
    de_meaned[2] = cloud[ni].z - fit.mean[2];
    const double weight = std::exp(-de_meaned.dot(de_meaned) / sq_radius);  // MLSResult::computeMLSWeight
    const double u = de_meaned.dot(fit.u_axis), v = de_meaned.dot(fit.v_axis);
    const double f = de_meaned.dot(fit.plane_normal);
    const double terms[kCoefficients] = {1.0, v, v * v, u, u * v, u * u};  // PCL's order of the terms
    for (int r = 0; r < kCoefficients; ++r) {
      const double weighted = weight * terms[r];
      for (int c = 0; c <= r; ++c) normal_matrix(r, c) += weighted * terms[c];  // the lower triangle
      rhs[r] += weighted * f;
    }
  }
  fit.c_vec =
      Eigen::LLT<Eigen::Matrix<double, kCoefficients, kCoefficients>, Eigen::Lower>(normal_matrix).solve(rhs);
}

// pcl::MovingLeastSquares (order 2, SIMPLE projection, no normals; SAMPLE_LOCAL_PLANE up-sampling)
// point for point: FitMlsSurface and PCL's own MLSResult projections on the neighbours a CellGrid of
// cells `cell_m` finds (the set PCL's radius search finds, in the grid's order where PCL's k-d tree gives
// its own; both orders depend on the cloud alone). Output in input order at any thread count.
Cloud::Ptr MovingLeastSquares(const Cloud::Ptr& cloud, const FilterOptions::Mls& o, double cell_m) {
  const std::optional<CellGrid> grid = CellGrid::Build(*cloud, cell_m);
  if (!grid) return PclMovingLeastSquares(cloud, o);
  constexpr int kCoefficients = 6;
  const double radius = o.search_radius_m;
  const float radius_sq = static_cast<float>(radius * radius);  // as PCL's KdTreeFLANN::radiusSearch
  // A point whose float distance is below radius_sq is truly within `reach` on every axis.
  const double reach = std::sqrt(static_cast<double>(radius_sq) * (1.0 + CellGrid::kFloatDistanceSlack)) +
                       CellGrid::kGridMarginM;
  const int block = static_cast<int>(std::ceil(reach / cell_m));
  const size_t n = cloud->size();
  auto out = std::make_shared<Cloud>();
  out->is_dense = true;
  if (o.upsampling_radius_m == 0.0) {
    std::vector<pcl::PointXYZ> projected(n);
    std::vector<uint8_t> kept(n, 0);
    struct Worker {
      const CellGrid& grid;
      const Cloud& cloud;
      const double radius, reach;
      const float radius_sq;
      const int block;
      pcl::PointXYZ* projected;
      uint8_t* kept;
      pcl::Indices neighbours{};
      pcl::MLSResult fit{};
      const pcl::PointXYZ* q = nullptr;
      void Start(const CellGrid::Entry& e) {
        neighbours.clear();
        q = &e.p;
      }
      bool WantsRow(double gap_sq) const { return gap_sq < reach * reach; }
      void Visit(const CellGrid::Entry& e) {
        if (FlannSqDist(*q, e.p) < radius_sq) neighbours.push_back(static_cast<pcl::index_t>(e.index));
      }
      void Finish(const CellGrid::Entry& e) {
        if (!grid.BlockHolds(e.index, block, reach)) grid.RadiusSearch(e.index, radius_sq, neighbours);
        if (neighbours.size() < 3) return;  // as PCL: no plane to fit, the point is dropped
        FitMlsSurface(cloud, e.index, neighbours, radius, fit);
        const Eigen::Vector3d p = fit.projectQueryPoint(pcl::MLSResult::SIMPLE, kCoefficients).point;
        projected[e.index] =
            pcl::PointXYZ(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2]));
        kept[e.index] = 1;
      }
    };
    grid->ForEachBlock(block, [&] {
      return Worker{*grid, *cloud, radius, reach, radius_sq, block, projected.data(), kept.data()};
    });
    out->reserve(n);
    for (size_t i = 0; i < n; ++i) {
      if (kept[i]) out->push_back(projected[i]);
    }
    return out;
  }
  // Up-sampling: many points out per point in; one point at a time, in input order per chunk.
  const double up_radius = o.upsampling_radius_m;
  const float up_step = static_cast<float>(o.upsampling_step_m);
  constexpr size_t kChunk = 512;
  std::vector<std::vector<pcl::PointXYZ>> parts((n + kChunk - 1) / kChunk);
  ParallelChunks(n, kChunk, [&](size_t begin, size_t end) {
    std::vector<pcl::PointXYZ>& part = parts[begin / kChunk];
    pcl::Indices neighbours;
    pcl::MLSResult fit;
    for (size_t i = begin; i < end; ++i) {
      grid->RadiusSearch(i, radius_sq, neighbours);
      if (neighbours.size() < 3) continue;
      FitMlsSurface(*cloud, i, neighbours, radius, fit);
      // MovingLeastSquares::computeMLSPointNormal's SAMPLE_LOCAL_PLANE loops, float steps and all.
      for (float u = -static_cast<float>(up_radius); u <= up_radius; u += up_step) {
        for (float v = -static_cast<float>(up_radius); v <= up_radius; v += up_step) {
          if (u * u + v * v < up_radius * up_radius) {
            const Eigen::Vector3d p = fit.projectPointSimpleToPolynomialSurface(u, v).point;
            part.emplace_back(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2]));
          }
        }
      }
    }
  });
  size_t total = 0;
  for (const auto& part : parts) total += part.size();
  out->reserve(total);
  for (const auto& part : parts) out->insert(out->end(), part.begin(), part.end());
  return out;
}

// A voxel cell: floor(coordinate / leaf) per axis, kept as floats so any finite input has a cell.
struct Cell {
  float x, y, z;
  bool operator==(const Cell& o) const { return x == o.x && y == o.y && z == o.z; }
  bool operator<(const Cell& o) const {  // pcl::VoxelGrid's order: z, then y, then x
    if (z != o.z) return z < o.z;
    if (y != o.y) return y < o.y;
    return x < o.x;
  }
};

struct CellHash {
  size_t operator()(const Cell& c) const {
    uint32_t bits[3];
    std::memcpy(bits, &c, sizeof(bits));
    uint64_t h = 1469598103934665603ull;
    for (uint32_t b : bits) h = (h ^ b) * 1099511628211ull;
    return static_cast<size_t>(h ^ (h >> 29));
  }
};

// MLS's radius-search reach for search_radius_m: a point whose FLANN float distance is below
// radius_sq is truly within it on every axis.
double MlsReach(float radius_sq) {
  return std::sqrt(static_cast<double>(radius_sq) * (1.0 + CellGrid::kFloatDistanceSlack)) +
         CellGrid::kGridMarginM;
}

// The block of cells that holds a point's MLS neighbours but for a hair (the few whose reach passes
// it get a radius search of their own: BlockHolds).
int MlsBlock(double reach, double cell_m) {
  return std::max(1, static_cast<int>(std::ceil(reach / cell_m - 1e-3)));
}

// Statistical outlier removal, then MLS smoothing, on one CellGrid walk of the SOR input: each
// point's visits feed both its k nearest (SOR) and its list of neighbours within the MLS radius;
// MLS then fits each kept point to its kept neighbours (what a radius search on SOR's output finds:
// the points do not move). The same results as StatisticalOutliers then MovingLeastSquares (SOR's
// kept set exactly, MLS to rounding: another order of summation) for one neighbour walk fewer.
Cloud::Ptr StatisticalOutliersThenMls(const Cloud::Ptr& cloud, const FilterOptions::StatisticalOutlier& s,
                                      const FilterOptions::Mls& m, double cell_m, double mls_cell_m) {
  const int k = cloud->size() >= 3 ? ClampedMeanK(*cloud, s.mean_k) : 0;
  std::optional<CellGrid> grid;
  if (cloud->size() >= 3 && k + 1 <= kFlannHeapThreshold) grid = CellGrid::Build(*cloud, cell_m);
  if (!grid) {
    const Cloud::Ptr kept = StatisticalOutliers(cloud, s, cell_m);
    return kept->empty() ? kept : MovingLeastSquares(kept, m, mls_cell_m);
  }
  const double radius = m.search_radius_m;
  const float radius_sq = static_cast<float>(radius * radius);
  const double reach = MlsReach(radius_sq);
  const int block = std::max(kSorBlock, MlsBlock(reach, cell_m));
  const size_t n = cloud->size();
  std::vector<float> distances(n);
  struct List {
    const std::vector<uint32_t>* arena;  // the walking worker's
    uint32_t begin, count;
  };
  std::vector<List> lists(n);
  std::mutex arenas_mutex;
  std::deque<std::vector<uint32_t>> arenas;  // one per worker; a deque keeps them in place
  FarSearch far(cloud);
  struct Worker {
    const CellGrid& grid;
    FarSearch& far;
    float* distances;
    List* lists;
    std::vector<uint32_t>& arena;
    const float radius_sq;
    const double reach;
    const int block;
    SorQuery sor;
    const pcl::PointXYZ* q = nullptr;
    size_t begin = 0;
    pcl::Indices scratch{};
    void Start(const CellGrid::Entry& e) {
      sor.count = 0;
      q = &e.p;
      begin = arena.size();
    }
    bool WantsRow(double gap_sq) const { return gap_sq < reach * reach || sor.WantsRow(gap_sq); }
    void Visit(const CellGrid::Entry& e) {
      const float d = FlannSqDist(*q, e.p);
      sor.Offer(d);
      if (d < radius_sq) arena.push_back(e.index);
    }
    void Finish(const CellGrid::Entry& e) {
      distances[e.index] = sor.MeanDistance(grid, far, e.index);
      if (!grid.BlockHolds(e.index, block, reach)) {
        grid.RadiusSearch(e.index, radius_sq, scratch);
        arena.resize(begin);
        arena.insert(arena.end(), scratch.begin(), scratch.end());
      }
      lists[e.index] =
          List{&arena, static_cast<uint32_t>(begin), static_cast<uint32_t>(arena.size() - begin)};
    }
  };
  grid->ForEachBlock(block, [&] {
    const std::lock_guard lock(arenas_mutex);
    return Worker{*grid, far,   distances.data(), lists.data(), arenas.emplace_back(), radius_sq,
                  reach, block, SorQuery{k + 1}};
  });
  const std::vector<uint8_t> kept = SorKept(distances, s.stddev_mul);
  const Cloud::Ptr sor_out = KeptPoints(*cloud, kept);
  std::vector<uint32_t> new_index(n, 0), old_index;
  old_index.reserve(sor_out->size());
  for (size_t i = 0; i < n; ++i) {
    if (!kept[i]) continue;
    new_index[i] = static_cast<uint32_t>(old_index.size());
    old_index.push_back(static_cast<uint32_t>(i));
  }
  std::vector<pcl::PointXYZ> projected(old_index.size());
  std::vector<uint8_t> fitted(old_index.size(), 0);
  ParallelChunks(old_index.size(), 512, [&](size_t begin, size_t end) {
    pcl::Indices neighbours;
    pcl::MLSResult fit;
    for (size_t i = begin; i < end; ++i) {
      const List& list = lists[old_index[i]];
      neighbours.clear();
      for (uint32_t t = 0; t < list.count; ++t) {
        const uint32_t j = (*list.arena)[list.begin + t];
        if (kept[j]) neighbours.push_back(static_cast<pcl::index_t>(new_index[j]));
      }
      if (neighbours.size() < 3) continue;  // as PCL: no plane to fit, the point is dropped
      FitMlsSurface(*sor_out, i, neighbours, radius, fit);
      const Eigen::Vector3d p = fit.projectQueryPoint(pcl::MLSResult::SIMPLE, 6).point;
      projected[i] =
          pcl::PointXYZ(static_cast<float>(p[0]), static_cast<float>(p[1]), static_cast<float>(p[2]));
      fitted[i] = 1;
    }
  });
  auto out = std::make_shared<Cloud>();
  out->reserve(projected.size());
  for (size_t i = 0; i < projected.size(); ++i) {
    if (fitted[i]) out->push_back(projected[i]);
  }
  out->is_dense = true;
  return out;
}

}  // namespace

void Validate(const FilterOptions& o) {
  if (o.pass_through) {
    static const char* kAxis[] = {"x", "y", "z"};
    for (int a = 0; a < 3; ++a) {
      if (!(o.pass_through->min[a] <= o.pass_through->max[a])) {
        ThrowInvalid("invalid_filters", std::string("filters.pass_through.min must be <= max (axis ") +
                                            kAxis[a] + ": " + Num(o.pass_through->min[a]) + " > " +
                                            Num(o.pass_through->max[a]) + ")");
      }
    }
  }
  if (const auto& s = o.statistical_outlier) {
    if (s->mean_k < 1 || s->mean_k > kMaxMeanK) Fail("statistical_outlier.mean_k", "in [1, 1000]", s->mean_k);
    if (!std::isfinite(s->stddev_mul) || !(s->stddev_mul > 0.0)) {
      Fail("statistical_outlier.stddev_mul", "a finite number > 0", s->stddev_mul);
    }
  }
  if (const auto& v = o.voxel_grid) {
    if (!(v->leaf_size_m >= kMinLeafM && v->leaf_size_m <= kMaxLeafM)) {
      Fail("voxel_grid.leaf_size_m", "in [0.001, 10]", v->leaf_size_m);
    }
  }
  if (const auto& m = o.mls) {
    if (!(m->search_radius_m > 0.0 && m->search_radius_m <= kMaxSearchRadiusM)) {
      Fail("mls.search_radius_m", "in (0, 5]", m->search_radius_m);
    }
    if (!std::isfinite(m->upsampling_radius_m) || m->upsampling_radius_m < 0.0) {
      Fail("mls.upsampling_radius_m", "a finite number >= 0", m->upsampling_radius_m);
    }
    if (!std::isfinite(m->upsampling_step_m) || m->upsampling_step_m < 0.0) {
      Fail("mls.upsampling_step_m", "a finite number >= 0", m->upsampling_step_m);
    }
    if ((m->upsampling_radius_m > 0.0) != (m->upsampling_step_m > 0.0)) {
      Fail("mls.upsampling_step_m", "0 when upsampling_radius_m is 0 and > 0 otherwise",
           m->upsampling_step_m);
    }
    if (m->upsampling_radius_m > 0.0) {
      if (m->upsampling_step_m > m->upsampling_radius_m) {
        Fail("mls.upsampling_step_m", "<= upsampling_radius_m", m->upsampling_step_m);
      }
      if (m->upsampling_radius_m > kMaxUpsamplingRatio * m->upsampling_step_m) {
        Fail("mls.upsampling_step_m", ">= upsampling_radius_m / 20", m->upsampling_step_m);
      }
    }
  }
}

Points3f PassThrough(const Points3f& points, const Eigen::Vector3f& min, const Eigen::Vector3f& max) {
  Points3f inside;
  inside.reserve(points.size());
  for (const Eigen::Vector3f& p : points) {
    if ((p.array() >= min.array()).all() && (p.array() <= max.array()).all()) inside.push_back(p);
  }
  return inside;
}

Points3f ApplyCloudFilters(const Points3f& points, const FilterOptions& o) {
  Validate(o);
  if (points.empty()) return {};
  if (!o.statistical_outlier && !o.voxel_grid && !o.mls) {
    Points3f finite;
    finite.reserve(points.size());
    std::copy_if(points.begin(), points.end(), std::back_inserter(finite), Finite);
    return finite;
  }
  Cloud::Ptr cloud = ToPcl(points);
  if (cloud->empty()) return {};
  // Each stage on as little as it needs (issue 11): the voxel grid first (a 640 x 480 frame at 3 cm
  // keeps a tenth of its points), then the outlier statistics and the surface fit on what is left.
  // After the voxel grid about one point is left per leaf: the neighbour grids use the leaf as cell.
  std::optional<double> leaf_m;
  if (o.voxel_grid) {
    leaf_m = o.voxel_grid->leaf_size_m;
    const float leaf = static_cast<float>(*leaf_m);
    cloud = PclVoxelGridIsSafe(*cloud, 1.0f / leaf) ? VoxelGridLikePcl(*cloud, leaf)
                                                    : ToPcl(VoxelCentroids(FromPcl(*cloud), *leaf_m));
  }
  // MLS cells a hair over half the radius: the block of cells within 2 holds every neighbour.
  const double mls_cell_m =
      o.mls ? std::max(leaf_m.value_or(0.0), o.mls->search_radius_m / 2 * (1.0 + kMlsCellSlack)) : 0.0;
  const auto& s = o.statistical_outlier;
  const auto& m = o.mls;
  if (s && m && leaf_m && m->upsampling_radius_m == 0.0 &&
      MlsBlock(MlsReach(static_cast<float>(m->search_radius_m * m->search_radius_m)), *leaf_m) <=
          kSorBlock + 1) {
    // After a voxel grid of about half the radius: one walk of the leaf grid serves both stages.
    if (!cloud->empty()) cloud = StatisticalOutliersThenMls(cloud, *s, *m, *leaf_m, mls_cell_m);
    return FromPcl(*cloud);
  }
  if (s && !cloud->empty())
    cloud = StatisticalOutliers(cloud, *s, leaf_m ? *leaf_m : SurfaceCellSize(*cloud, kSorPointsPerCell));
  if (m && !cloud->empty()) cloud = MovingLeastSquares(cloud, *m, mls_cell_m);
  return FromPcl(*cloud);
}

Points3f ApplyCloudFiltersWithPcl(const Points3f& points, const FilterOptions& o) {
  Validate(o);
  if (points.empty()) return {};
  Cloud::Ptr cloud = ToPcl(points);
  if (cloud->empty()) return {};
  if (o.voxel_grid) cloud = PclVoxelGrid(cloud, *o.voxel_grid);
  if (o.statistical_outlier && cloud->size() >= 3)
    cloud = PclStatisticalOutliers(cloud, *o.statistical_outlier);
  if (o.mls && !cloud->empty()) cloud = PclMovingLeastSquares(cloud, *o.mls);
  return FromPcl(*cloud);
}

Points3f VoxelCentroids(const Points3f& points, double leaf_size_m) {
  // Same cell arithmetic as pcl::VoxelGrid: floor(coordinate * (1 / leaf)) in float.
  const float inverse_leaf = 1.0f / static_cast<float>(leaf_size_m);
  struct Sum {
    Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
    size_t count = 0;
  };
  std::unordered_map<Cell, size_t, CellHash> index_of_cell;
  std::vector<Cell> cells;
  std::vector<Sum> sums;
  for (const Eigen::Vector3f& p : points) {
    if (!Finite(p)) continue;
    // + 0.0f turns -0 into +0 so that both land in the same cell, as PCL's int cast does.
    const Cell cell{std::floor(p.x() * inverse_leaf) + 0.0f, std::floor(p.y() * inverse_leaf) + 0.0f,
                    std::floor(p.z() * inverse_leaf) + 0.0f};
    const auto [it, inserted] = index_of_cell.try_emplace(cell, cells.size());
    if (inserted) {
      cells.push_back(cell);
      sums.emplace_back();
    }
    Sum& sum = sums[it->second];
    sum.xyz += p.cast<double>();
    ++sum.count;
  }
  std::vector<size_t> order(cells.size());
  for (size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) { return cells[a] < cells[b]; });
  Points3f centroids;
  centroids.reserve(order.size());
  for (size_t i : order)
    centroids.push_back((sums[i].xyz / static_cast<double>(sums[i].count)).cast<float>());
  return centroids;
}

}  // namespace mapfuse::core
