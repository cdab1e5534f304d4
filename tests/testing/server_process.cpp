#include "testing/server_process.h"

#include <fcntl.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <system_error>
#include <thread>

namespace mapfuse::testing {
namespace {

using Clock = std::chrono::steady_clock;

constexpr auto kStartTimeout = std::chrono::seconds(20);
constexpr auto kTerminateTimeout = std::chrono::seconds(30);  // then SIGKILL: a hung shutdown fails the test
constexpr auto kPollInterval = std::chrono::milliseconds(20);

std::filesystem::path MakeTempDir() {
  const char* base = std::getenv("TMPDIR");
  std::string pattern =
      std::string(base != nullptr && *base != '\0' ? base : "/tmp") + "/mapfuse-test-XXXXXX";
  if (::mkdtemp(pattern.data()) == nullptr) {
    throw std::runtime_error("ServerProcess: mkdtemp(" + pattern + "): " + std::strerror(errno));
  }
  return pattern;
}

// Exit code, or 128 + signal as a shell reports it.
int DecodeStatus(int status) {
  if (WIFEXITED(status)) return WEXITSTATUS(status);
  if (WIFSIGNALED(status)) return 128 + WTERMSIG(status);
  return -1;
}

}  // namespace

ServerProcess::ServerProcess(std::vector<std::string> extra_args, StartWait wait)
    : dir_(MakeTempDir()), extra_args_(std::move(extra_args)) {
  try {
    Start(wait);
  } catch (...) {
    std::error_code ec;
    std::filesystem::remove_all(dir_, ec);
    throw;
  }
}

ServerProcess::~ServerProcess() {
  if (running()) {
    ::kill(pid_, SIGKILL);
    Wait();
  }
  std::error_code ec;
  std::filesystem::remove_all(dir_, ec);
}

void ServerProcess::Start(StartWait wait) {
  const std::filesystem::path port_file = dir_ / "port";
  std::error_code ec;
  std::filesystem::remove(port_file, ec);
  port_ = 0;

  auto given = [this](const char* flag) {
    return std::find(extra_args_.begin(), extra_args_.end(), flag) != extra_args_.end();
  };
  // MAPFUSE_MAPFUSED: another mapfused binary (benchmarks run one client against a before and an
  // after build); tests use the build's own.
  const char* binary = std::getenv("MAPFUSE_MAPFUSED");
  std::vector<std::string> args = {binary != nullptr && *binary != '\0' ? binary : MAPFUSE_MAPFUSED_PATH, "--port-file",
                                   port_file.string()};
  if (!given("--port")) args.insert(args.end(), {"--port", "0"});
  if (!given("--db")) args.insert(args.end(), {"--db", db_path().string()});
  args.insert(args.end(), extra_args_.begin(), extra_args_.end());
  std::vector<char*> argv;
  for (std::string& arg : args) argv.push_back(arg.data());
  argv.push_back(nullptr);

  const std::string log_path = (dir_ / "stderr.log").string();
  const int log_fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  const int null_fd = ::open("/dev/null", O_RDONLY | O_CLOEXEC);
  if (log_fd < 0 || null_fd < 0) throw std::runtime_error("ServerProcess: cannot open " + log_path);
  const pid_t parent = ::getpid();

  const pid_t pid = ::fork();
  if (pid == 0) {
    // Child: only async-signal-safe calls until exec.
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);  // a crashed test leaves no server behind
    if (::getppid() != parent) ::_exit(127);
    ::dup2(null_fd, STDIN_FILENO);
    ::dup2(log_fd, STDOUT_FILENO);
    ::dup2(log_fd, STDERR_FILENO);
    sigset_t none;
    sigemptyset(&none);
    ::sigprocmask(SIG_SETMASK, &none, nullptr);
    ::signal(SIGPIPE, SIG_DFL);
    ::signal(SIGTERM, SIG_DFL);
    ::signal(SIGINT, SIG_DFL);
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  const int fork_errno = errno;
  ::close(log_fd);
  ::close(null_fd);
  if (pid < 0) throw std::runtime_error(std::string("ServerProcess: fork: ") + std::strerror(fork_errno));
  pid_ = pid;
  exit_status_ = -1;

  const auto deadline = Clock::now() + kStartTimeout;
  while (Clock::now() < deadline) {
    if (!running()) {
      throw std::runtime_error("mapfused exited with status " + std::to_string(exit_status_) +
                               " before it was ready; its stderr ends with:\n" + StderrTail());
    }
    if (port_ == 0) {
      std::ifstream in(port_file);
      int port = 0;
      if (in >> port && port > 0 && port < 65536) port_ = static_cast<uint16_t>(port);
    }
    if (port_ != 0) {
      try {
        HttpClient client(port_, 2);
        // /readyz: since issue 11 the server listens before the stored maps are restored.
        const HttpResponse health = client.Get(wait == StartWait::kReady ? "/readyz" : "/healthz");
        if (health.status == 200) return;
        // A binary older than /readyz (MAPFUSE_MAPFUSED) restores its maps before it listens.
        if (wait == StartWait::kReady && health.status == 404 && std::getenv("MAPFUSE_MAPFUSED") != nullptr) return;
        // A TLS-only server (--tls-cert) answers plain HTTP with this: it is up.
        if (health.status == 400 && health.body.find("\"tls_required\"") != std::string::npos) return;
      } catch (const std::runtime_error&) {
        // not answering yet
      }
    }
    std::this_thread::sleep_for(kPollInterval);
  }
  ::kill(pid_, SIGKILL);
  Wait();
  throw std::runtime_error(std::string("mapfused did not answer ") +
                           (wait == StartWait::kReady ? "/readyz" : "/healthz") + " within 20 s (port file " +
                           std::string(port_ == 0 ? "absent" : "read") + "); its stderr ends with:\n" +
                           StderrTail());
}

bool ServerProcess::running() {
  if (pid_ < 0) return false;
  int status = 0;
  const pid_t done = ::waitpid(pid_, &status, WNOHANG);
  if (done == 0) return true;
  exit_status_ = done == pid_ ? DecodeStatus(status) : -1;
  pid_ = -1;
  return false;
}

int ServerProcess::Wait() {
  if (pid_ < 0) return exit_status_;
  int status = 0;
  pid_t done;
  do {
    done = ::waitpid(pid_, &status, 0);
  } while (done < 0 && errno == EINTR);
  exit_status_ = done == pid_ ? DecodeStatus(status) : -1;
  pid_ = -1;
  return exit_status_;
}

int ServerProcess::Signal(int signal) {
  if (!running()) return exit_status_;
  ::kill(pid_, signal);
  if (signal == SIGKILL) return Wait();
  const auto deadline = Clock::now() + kTerminateTimeout;
  while (Clock::now() < deadline) {
    if (!running()) return exit_status_;
    std::this_thread::sleep_for(kPollInterval);
  }
  ::kill(pid_, SIGKILL);
  return Wait();
}

int ServerProcess::Terminate() { return Signal(SIGTERM); }

int ServerProcess::Kill() { return Signal(SIGKILL); }

void ServerProcess::Restart(StartWait wait) {
  if (running()) Kill();
  Start(wait);
}

void ServerProcess::Restart(std::vector<std::string> extra_args, StartWait wait) {
  extra_args_ = std::move(extra_args);
  Restart(wait);
}

std::string ServerProcess::stderr_text() const {
  std::ifstream in(dir_ / "stderr.log", std::ios::binary);
  std::ostringstream out;
  out << in.rdbuf();
  return out.str();
}

std::string ServerProcess::StderrTail(size_t max_bytes) const {
  std::string text = stderr_text();
  if (text.size() > max_bytes) text = "..." + text.substr(text.size() - max_bytes);
  return text;
}

}  // namespace mapfuse::testing
