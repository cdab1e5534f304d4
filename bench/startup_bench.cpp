// Start-up of mapfused on a database holding one big map (issue 11, "Start fast"): the time from
// exec to listening (GET /healthz answers 200) and to ready (GET /readyz answers 200), for each
// mapfused binary given. A binary older than issue 11 has no /readyz (404): it listens only once
// every map is restored, so its ready time is its listening time.
//
//   build/bench/startup_bench [leaves=10000000] [runs=3] [mapfused ...]
// (STARTUP_BENCH_KEEP=1 keeps the databases and the servers' log in /tmp/mapfuse-startup-bench-*.)
//
// The database is made once through the API of the first binary (a synthetic .ot of `leaves`
// leaves at depth 16 imported into one map, so the server stores it as any import), then each
// binary is started `runs` times on its copy, in turn. Prints every run and the medians. Give the
// older binary first.
#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "mapfuse/core/change_set.h"
#include "mapfuse/core/occupancy_map.h"
#include "synthetic_map.h"
#include "testing/http_client.h"

namespace {

using Clock = std::chrono::steady_clock;
using mapfuse::bench::SyntheticMap;
using mapfuse::testing::HttpClient;

double Seconds(Clock::time_point t0, Clock::time_point t1) {
  return std::chrono::duration<double>(t1 - t0).count();
}

struct Run {
  double listening_s = 0;
  double ready_s = 0;
};

struct Launched {
  pid_t pid = -1;
  Clock::time_point started;
};

// Starts `binary --db db --port 0 --port-file <dir>/port extra...`, its output appended to
// <dir>/server.log.
Launched Launch(const std::string& binary, const std::filesystem::path& db, const std::filesystem::path& dir,
                const std::vector<std::string>& extra = {}) {
  std::filesystem::remove(dir / "port");
  std::vector<std::string> args = {
      binary, "--db", db.string(), "--port", "0", "--port-file", (dir / "port").string()};
  args.insert(args.end(), extra.begin(), extra.end());
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const int log_fd = ::open((dir / "server.log").c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  Launched l;
  l.started = Clock::now();
  l.pid = ::fork();
  if (l.pid == 0) {
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    ::dup2(log_fd, STDOUT_FILENO);
    ::dup2(log_fd, STDERR_FILENO);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  ::close(log_fd);
  return l;
}

// GET /readyz's period once listening: STARTUP_BENCH_POLL_MS, default 20. Each poll is one request
// (and a log line) on the server's io thread, which competes with the restore on a 2-core machine.
int ReadyPollMs() {
  const char* text = std::getenv("STARTUP_BENCH_POLL_MS");
  return text != nullptr && std::atoi(text) > 0 ? std::atoi(text) : 20;
}

// Polls the port file and GET /healthz every 2 ms until it answers, then GET /readyz every
// ReadyPollMs() on the same connection.
Run WaitStarted(const Launched& l, const std::filesystem::path& dir, uint16_t* port_out = nullptr) {
  Run run;
  uint16_t port = 0;
  bool listening = false;
  std::unique_ptr<HttpClient> client;
  for (;;) {
    int status = 0;
    if (::waitpid(l.pid, &status, WNOHANG) == l.pid) {
      throw std::runtime_error("mapfused exited during its start; see " + (dir / "server.log").string());
    }
    if (port == 0) {
      std::ifstream in(dir / "port");
      int p = 0;
      if (in >> p && p > 0) port = static_cast<uint16_t>(p);
    }
    if (port != 0) {
      try {
        if (!client) client = std::make_unique<HttpClient>(port, 5);
        if (!listening && client->Get("/healthz").status == 200) {
          run.listening_s = Seconds(l.started, Clock::now());
          listening = true;
        }
        if (listening) {
          const int ready = client->Get("/readyz").status;
          if (ready == 200 || ready == 404) {  // 404: before issue 11, ready once listening
            run.ready_s = ready == 200 ? Seconds(l.started, Clock::now()) : run.listening_s;
            break;
          }
        }
      } catch (const std::runtime_error&) {
        client.reset();  // not accepting yet
      }
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(listening ? ReadyPollMs() : 2));
  }
  if (port_out != nullptr) *port_out = port;
  return run;
}

int Stop(const Launched& l) {
  ::kill(l.pid, SIGTERM);
  int status = 0;
  ::waitpid(l.pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  const size_t leaves = argc > 1 ? std::stoul(argv[1]) : 10'000'000;
  const int runs = argc > 2 ? std::atoi(argv[2]) : 3;
  std::vector<std::string> binaries;
  for (int i = 3; i < argc; ++i) binaries.emplace_back(argv[i]);
  if (binaries.empty()) binaries.emplace_back(MAPFUSE_MAPFUSED_PATH);
  constexpr double kResolutionM = 0.05;

  // The database, through the API of the first binary (an older one cannot open a database a
  // newer one has migrated); each binary then gets its own copy, migrated by a first start that is
  // not counted (it also brings the files into the page cache for every run alike).
  char dir_template[] = "/tmp/mapfuse-startup-bench-XXXXXX";
  if (::mkdtemp(dir_template) == nullptr) throw std::runtime_error("mkdtemp");
  const std::filesystem::path dir = dir_template;
  const std::filesystem::path made = dir / "made.db";
  {
    const auto t_make = Clock::now();
    std::string ot;
    {
      const mapfuse::core::OccupancyMap map = SyntheticMap(leaves, kResolutionM);
      std::ostringstream out;
      map.WriteFull(out);
      ot = out.str();
      std::printf("synthetic map: %zu leaves, %.1f MB as .ot\n", map.NumLeaves(),
                  static_cast<double>(ot.size()) / 1e6);
    }
    const Launched maker = Launch(
        binaries[0], made, dir,
        {"--max-import-nodes", "100000000", "--max-body-bytes", "2GiB", "--max-map-leaves", "100000000"});
    uint16_t port = 0;
    WaitStarted(maker, dir, &port);
    HttpClient http(port, 900);
    auto created = http.Post("/v1/maps", R"({"name":"big","resolution_m":0.05})");
    if (created.status != 201) throw std::runtime_error("create: " + created.body);
    auto imported = http.Post("/v1/maps/1/octomap", ot, "application/octet-stream");
    if (imported.status != 200) throw std::runtime_error("import: " + imported.body.substr(0, 300));
    std::printf("made in %.1f s: %s\n", Seconds(t_make, Clock::now()), imported.body.c_str());
    std::printf("map: %s\n", http.Get("/v1/maps/1").body.substr(0, 400).c_str());
    if (Stop(maker) != 0) throw std::runtime_error("the maker server did not stop cleanly");
  }
  std::printf("database: %.1f MB\n", static_cast<double>(std::filesystem::file_size(made)) / 1e6);
  std::vector<std::filesystem::path> dbs;
  for (size_t b = 0; b < binaries.size(); ++b) {
    dbs.push_back(dir / ("run" + std::to_string(b) + ".db"));
    std::filesystem::copy_file(made, dbs.back());
    const Launched warm = Launch(binaries[b], dbs[b], dir);
    const Run run = WaitStarted(warm, dir);
    Stop(warm);
    std::printf("warm-up %s: listening %.3f s, ready %.3f s (not counted)\n", binaries[b].c_str(),
                run.listening_s, run.ready_s);
  }

  std::vector<std::vector<Run>> results(binaries.size());
  for (int r = 0; r < runs; ++r) {
    for (size_t b = 0; b < binaries.size(); ++b) {  // interleaved: machine load hits each alike
      const Launched l = Launch(binaries[b], dbs[b], dir);
      const Run run = WaitStarted(l, dir);
      Stop(l);
      results[b].push_back(run);
      std::printf("run %d %s: listening %.3f s, ready %.3f s\n", r + 1, binaries[b].c_str(), run.listening_s,
                  run.ready_s);
      std::fflush(stdout);
    }
  }
  for (size_t b = 0; b < binaries.size(); ++b) {
    std::vector<double> listening, ready;
    for (const Run& run : results[b]) {
      listening.push_back(run.listening_s);
      ready.push_back(run.ready_s);
    }
    std::printf("median of %d, %s: listening %.3f s, ready %.3f s\n", runs, binaries[b].c_str(),
                Median(listening), Median(ready));
  }
  if (std::getenv("STARTUP_BENCH_KEEP") != nullptr) {
    std::printf("kept %s (STARTUP_BENCH_KEEP)\n", dir.c_str());
  } else {
    std::filesystem::remove_all(dir);
  }
  return 0;
}
