// What a map costs in mapfused's memory (issue 11, "Memory"): the server's resident set per leaf at
// steady state after an import and after a restart, and its peak (VmHWM) during each, against stock
// OctoMap reading the same file in a process of its own (its RSS per leaf and memoryUsage()).
//
//   build/bench/memory_bench [leaves=400000,3000000,10000000] [runs=3]
// MAPFUSE_MAPFUSED selects the server binary (default: this build's).
//
// Each map is a synthetic .ot of that many full-depth leaves that do not prune (bench/synthetic_map.h).
// Per run: a fresh server on an empty database; RSS once ready (the baseline); the peak is reset
// (/proc/PID/clear_refs 5), the .ot imported through POST /v1/maps/1/octomap and one small scan
// posted (the write that brings the second copy up to date); then VmHWM (import peak) and VmRSS
// (steady); then the server is restarted on that database: VmRSS once ready (steady
// after restore) and VmHWM (restore peak). Every figure is (RSS - baseline) / leaves.
#include <malloc.h>
#include <sys/wait.h>
#include <unistd.h>

#include <octomap/AbstractOcTree.h>
#include <octomap/OcTree.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include "synthetic_map.h"
#include "testing/server_process.h"

namespace {

using mapfuse::testing::ServerProcess;

// A field of /proc/PID/status in bytes ("VmRSS", "VmHWM").
double StatusBytes(pid_t pid, const std::string& field) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(field + ":", 0) == 0) return std::stod(line.substr(field.size() + 1)) * 1024.0;
  }
  throw std::runtime_error("no " + field + " in /proc/" + std::to_string(pid) + "/status");
}

void ResetPeak(pid_t pid) {
  std::ofstream out("/proc/" + std::to_string(pid) + "/clear_refs");
  out << "5";
  if (!out) throw std::runtime_error("cannot reset VmHWM of " + std::to_string(pid) + " (needs root)");
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

struct StockFigures {
  double rss_per_leaf = 0;
  double memory_usage_per_leaf = 0;
};

// Stock OctoMap reads the .ot in a child process; its RSS growth per leaf and memoryUsage() per leaf.
StockFigures StockRead(const std::string& ot) {
  std::fflush(stdout);
  int fds[2];
  if (::pipe(fds) != 0) throw std::runtime_error("pipe");
  const pid_t child = ::fork();
  if (child == 0) {
    ::close(fds[0]);
    std::istringstream in(ot);
    ::malloc_trim(0);  // the parent's freed heap would otherwise be reused without growing RSS
    const double before = StatusBytes(::getpid(), "VmRSS");
    std::unique_ptr<octomap::AbstractOcTree> tree(octomap::AbstractOcTree::read(in));
    const double after = StatusBytes(::getpid(), "VmRSS");
    auto* oc = dynamic_cast<octomap::OcTree*>(tree.get());
    const double leaves = oc != nullptr ? static_cast<double>(oc->getNumLeafNodes()) : 1.0;
    double out[2] = {(after - before) / leaves, oc != nullptr ? static_cast<double>(oc->memoryUsage()) / leaves : 0};
    if (::write(fds[1], out, sizeof out) != static_cast<ssize_t>(sizeof out)) ::_exit(1);
    ::_exit(0);
  }
  ::close(fds[1]);
  double in[2] = {0, 0};
  const bool ok = ::read(fds[0], in, sizeof in) == static_cast<ssize_t>(sizeof in);
  ::close(fds[0]);
  int status = 0;
  ::waitpid(child, &status, 0);
  if (!ok) throw std::runtime_error("the stock reader failed");
  return {in[0], in[1]};
}

struct ServerFigures {
  double import_peak = 0, import_steady = 0, restore_peak = 0, restore_steady = 0;
  double baseline_mib = 0, import_s = 0;
};

ServerFigures ServerRun(const std::string& ot, size_t leaves) {
  const std::vector<std::string> args = {"--max-import-nodes", "100000000", "--max-body-bytes", "2GiB",
                                         "--max-map-leaves", "100000000", "--log-level", "warn"};
  ServerProcess server(args);
  auto http = server.Client(900);
  const double baseline = StatusBytes(server.pid(), "VmRSS");
  auto created = http.Post("/v1/maps", R"({"name":"big","resolution_m":0.05})");
  if (created.status != 201) throw std::runtime_error("create: " + created.body);
  ResetPeak(server.pid());
  const auto t0 = std::chrono::steady_clock::now();
  auto imported = http.Post("/v1/maps/1/octomap", ot, "application/octet-stream");
  const auto t1 = std::chrono::steady_clock::now();
  if (imported.status != 200) throw std::runtime_error("import: " + imported.body.substr(0, 300));
  ServerFigures f;
  const double n = static_cast<double>(leaves);
  f.baseline_mib = baseline / (1 << 20);
  f.import_s = std::chrono::duration<double>(t1 - t0).count();
  // One small scan: the write after an import brings the second (left-right) copy up to date, the
  // moment both copies and the import's change set could coexist.
  const float point[3] = {0.3f, 0.2f, 0.1f};
  auto scanned = http.Post("/v1/maps/1/scans?origin=0,0,0",
                           std::string(reinterpret_cast<const char*>(point), sizeof point), "application/octet-stream");
  if (scanned.status != 200) throw std::runtime_error("scan: " + scanned.body.substr(0, 300));
  f.import_peak = (StatusBytes(server.pid(), "VmHWM") - baseline) / n;
  f.import_steady = (StatusBytes(server.pid(), "VmRSS") - baseline) / n;
  if (server.Terminate() != 0) throw std::runtime_error("the server did not stop cleanly");
  server.Restart();
  f.restore_peak = (StatusBytes(server.pid(), "VmHWM") - baseline) / n;
  f.restore_steady = (StatusBytes(server.pid(), "VmRSS") - baseline) / n;
  return f;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<size_t> sizes;
  {
    std::stringstream list(argc > 1 ? argv[1] : "400000,3000000,10000000");
    std::string item;
    while (std::getline(list, item, ',')) sizes.push_back(std::stoul(item));
  }
  const int runs = argc > 2 ? std::atoi(argv[2]) : 3;
  std::printf("B per leaf (RSS growth / leaves); medians of %d runs\n", runs);
  std::printf("%10s | %13s %13s | %11s %11s %12s %12s | %8s\n", "leaves", "stock RSS", "stock memUse", "import pk",
              "import st", "restore pk", "restore st", "import s");
  for (const size_t leaves : sizes) {
    std::string ot;
    {
      const mapfuse::core::OccupancyMap map = mapfuse::bench::SyntheticMap(leaves, 0.05);
      std::ostringstream out;
      map.WriteFull(out);
      ot = out.str();
    }
    const StockFigures stock = StockRead(ot);
    std::vector<double> ip, is, rp, rs, secs;
    for (int r = 0; r < runs; ++r) {
      const ServerFigures f = ServerRun(ot, leaves);
      std::fprintf(stderr, "  %zu run %d: baseline %.1f MiB, import peak %.1f steady %.1f, restore peak %.1f steady %.1f B/leaf, import %.2f s\n",
                   leaves, r + 1, f.baseline_mib, f.import_peak, f.import_steady, f.restore_peak, f.restore_steady,
                   f.import_s);
      ip.push_back(f.import_peak);
      is.push_back(f.import_steady);
      rp.push_back(f.restore_peak);
      rs.push_back(f.restore_steady);
      secs.push_back(f.import_s);
    }
    std::printf("%10zu | %13.1f %13.1f | %11.1f %11.1f %12.1f %12.1f | %8.2f\n", leaves, stock.rss_per_leaf,
                stock.memory_usage_per_leaf, Median(ip), Median(is), Median(rp), Median(rs), Median(secs));
    std::fflush(stdout);
  }
  return 0;
}
