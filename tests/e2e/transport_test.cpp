// The transport against a real mapfused: HTTPS, WSS and the event feed over TLS with a certificate
// made at test time by the `openssl` command; plain HTTP to a TLS port; bad certificate or key at
// start; the connection and event-watcher caps (total and per client address: the tests bind source
// addresses 127.0.0.2... as distinct clients, which Linux routes to lo); slow request bodies; the
// open-file limit; the bounded SIGTERM.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <optional>
#include <set>
#include <thread>

#include "stream_fixture.h"
#include "testing/tls_client.h"

namespace mapfuse::e2e {
namespace {

namespace fs = std::filesystem;

constexpr double kResolution = 0.1;

/// A temporary directory with a self-signed certificate for localhost / 127.0.0.1 (cert.pem,
/// key.pem) and a second, unrelated key (other_key.pem), made by the openssl command.
class Certificate {
 public:
  Certificate() {
    dir_ = fs::temp_directory_path() /
           ("mapfuse-tls-" + std::to_string(::getpid()) + "-" + std::to_string(counter_++));
    fs::create_directories(dir_);
    Run("openssl req -x509 -newkey rsa:2048 -nodes -subj /CN=localhost -days 1 "
        "-addext subjectAltName=DNS:localhost,IP:127.0.0.1 -keyout " +
        key().string() + " -out " + cert().string());
    Run("openssl genpkey -algorithm RSA -pkeyopt rsa_keygen_bits:2048 -out " + other_key().string());
  }
  ~Certificate() {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }

  fs::path cert() const { return dir_ / "cert.pem"; }
  fs::path key() const { return dir_ / "key.pem"; }
  fs::path other_key() const { return dir_ / "other_key.pem"; }
  const fs::path& dir() const { return dir_; }

  /// The server flags serving this certificate.
  std::vector<std::string> Flags() const {
    return {"--tls-cert", cert().string(), "--tls-key", key().string()};
  }

  /// Client options trusting this certificate.
  testing::TlsClientOptions Trusting(const std::string& source = {}) const {
    testing::TlsClientOptions o;
    o.ca_file = cert().string();
    o.source_address = source;
    o.timeout_s = 30;
    return o;
  }

 private:
  static void Run(const std::string& command) {
    const std::string quiet = command + " >/dev/null 2>&1";
    ASSERT_EQ(std::system(quiet.c_str()), 0) << command;
  }

  static inline int counter_ = 0;
  fs::path dir_;
};

/// Plain-TCP client options from `source` (a loopback address other than 127.0.0.1).
testing::TlsClientOptions From(const std::string& source, double timeout_s = 30) {
  testing::TlsClientOptions o;
  o.tls = false;
  o.source_address = source;
  o.timeout_s = timeout_s;
  return o;
}

/// The header of a request whose body will never all arrive.
std::string SlowBodyHead(uint16_t port) {
  return "POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
         "\r\nContent-Type: application/json\r\nContent-Length: 1000000\r\n\r\n{\"na";
}

void ExpectErrorCode(const testing::HttpResponse& r, int status, const std::string& code) {
  EXPECT_EQ(r.status, status) << r.body;
  const json j = json::parse(r.body, nullptr, false);
  ASSERT_TRUE(j.is_object() && j.contains("error")) << r.body;
  EXPECT_EQ(j["error"].value("code", ""), code) << r.body;
  EXPECT_FALSE(j["error"].value("message", "").empty());
}

/// Repeats `get` until it answers 200 (a released slot is freed asynchronously), at most ~10 s.
template <class F>
int EventuallyOk(F&& get) {
  int status = 0;
  for (int i = 0; i < 100 && status != 200; ++i) {
    try {
      status = get();
    } catch (const std::runtime_error&) {
      status = -1;
    }
    if (status != 200) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  return status;
}

std::string Hello(const std::string& robot) {
  json sensors = json::array({{{"id", 0}, {"type", "cloud"}, {"T_base_sensor", {0, 0, 0, 0, 0, 0, 1}}}});
  return json{
      {"op", "hello"}, {"protocol", 1}, {"robot", robot}, {"pose_source", "client"}, {"sensors", sensors}}
      .dump();
}

json ReceiveOp(testing::TlsWsClient& ws, const std::string& op) {
  for (;;) {
    auto m = ws.Receive();
    if (!m) {
      ADD_FAILURE() << "closed (" << ws.close_code() << ") waiting for " << op;
      return {};
    }
    json j = json::parse(m->second, nullptr, false);
    if (j.is_object() && j.value("op", "") == op) return j;
  }
}

// ---- TLS ------------------------------------------------------------------------------------------

class TransportTlsTest : public MapfusedTest {
 public:
  void SetUp() override { Start(certificate_.Flags()); }
  testing::TlsHttpClient Https(const std::string& source = {}) {
    return testing::TlsHttpClient(server().port(), certificate_.Trusting(source));
  }
  Certificate certificate_;
};

TEST_F(TransportTlsTest, HttpsAnswersRequestsOnOneConnection) {
  testing::TlsHttpClient https = Https();
  const testing::HttpResponse health = https.Get("/healthz");
  EXPECT_EQ(health.status, 200) << health.body;
  EXPECT_EQ(health.Header("server").rfind("mapfused/", 0), 0u);
  const testing::HttpResponse created =
      https.Request("POST", "/v1/maps", R"({"name":"tls","resolution_m":0.1})", "application/json");
  ASSERT_EQ(created.status, 201) << created.body;
  const int64_t id = json::parse(created.body)["id"];
  // The same TLS connection, kept alive.
  const testing::HttpResponse got = https.Get("/v1/maps/" + std::to_string(id));
  EXPECT_EQ(got.status, 200);
  EXPECT_EQ(json::parse(got.body)["name"], "tls");
}

TEST_F(TransportTlsTest, PlainHttpToTheTlsPortIsRefusedClearly) {
  ExpectErrorCode(http().Get("/healthz"), 400, "tls_required");
  testing::TlsHttpClient plain(server().port(), From("127.0.0.3"));
  ExpectErrorCode(plain.Request("POST", "/v1/maps", R"({"name":"x","resolution_m":0.1})", "application/json"),
                  400, "tls_required");
  EXPECT_EQ(Https().Get("/v1/maps").status, 200);
  EXPECT_EQ(json::parse(Https().Get("/v1/maps").body)["maps"].size(), 0u);  // nothing was created
}

TEST_F(TransportTlsTest, SilentConnectionIsClosedAfterTheHandshakeTimeout) {
  Start(([&] {
    auto flags = certificate_.Flags();
    flags.insert(flags.end(), {"--read-header-timeout-s", "0.5"});
    return flags;
  })());
  testing::TlsHttpClient silent(server().port(), From("127.0.0.4", 20));
  EXPECT_TRUE(silent.WaitForClose());  // not a TLS handshake, nor a request: closed, not held
  EXPECT_EQ(Https().Get("/healthz").status, 200);
}

TEST_F(TransportTlsTest, WssStreamSessionFusesAndAcknowledgesFrames) {
  const int64_t id =
      json::parse(Https()
                      .Request("POST", "/v1/maps", R"({"name":"wss","resolution_m":0.1})", "application/json")
                      .body)["id"];
  testing::TlsWsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream",
                          certificate_.Trusting());
  ws.SendText(Hello("tls-robot"));
  EXPECT_EQ(ReceiveOp(ws, "welcome")["map_id"], id);
  core::Points3f wall;
  for (float y = -0.5f; y <= 0.5f; y += 0.1f) wall.emplace_back(1.05f, y, 0.05f);
  const core::Pose3 I = core::Pose3::Identity();
  ws.SendBinary(Frame(kCloud, 1, 1, 0, CloudPayload(wall), &I));
  ws.SendText(R"({"op":"bye"})");
  const json bye = ReceiveOp(ws, "bye");
  EXPECT_EQ(bye["version"], 1);
  EXPECT_FALSE(ws.Receive());
  EXPECT_EQ(ws.close_code(), 1000);
  const json map = json::parse(Https().Get("/v1/maps/" + std::to_string(id)).body);
  EXPECT_EQ(map["version"], 1);
}

TEST_F(TransportTlsTest, SigtermClosesWssStreamsWith1001) {
  const int64_t id =
      json::parse(Https()
                      .Request("POST", "/v1/maps", R"({"name":"bye","resolution_m":0.1})", "application/json")
                      .body)["id"];
  testing::TlsWsClient ws(server().port(), "/v1/maps/" + std::to_string(id) + "/stream",
                          certificate_.Trusting());
  ws.SendText(Hello("tls-robot"));
  ReceiveOp(ws, "welcome");
  ::kill(server().pid(), SIGTERM);
  while (ws.Receive()) {
  }
  EXPECT_EQ(ws.close_code(), 1001);
  EXPECT_EQ(server().Terminate(), 0);  // SIGTERM again is harmless; SIGKILL after 30 s fails it
}

TEST_F(TransportTlsTest, EventFeedWorksOverTls) {
  const int64_t id = json::parse(
      Https()
          .Request("POST", "/v1/maps", R"({"name":"feed","resolution_m":0.1})", "application/json")
          .body)["id"];
  testing::TlsHttpClient watcher = Https();
  ASSERT_EQ(watcher.OpenEventStream("/v1/maps/" + std::to_string(id) + "/events"), 200);
  const std::string points = R"({"origin":[0,0,0.05],"points":[[1.05,0.05,0.05],[1.05,0.15,0.05]]})";
  const testing::HttpResponse scan =
      Https().Request("POST", "/v1/maps/" + std::to_string(id) + "/scans", points, "application/json");
  ASSERT_EQ(scan.status, 200) << scan.body;
  std::set<uint64_t> versions;
  while (versions.count(1) == 0) {
    const std::optional<std::string> block = watcher.NextEventBlock();
    ASSERT_TRUE(block) << "the feed closed";
    if (block->rfind("event: version", 0) != 0 && block->find("\nevent: version") == std::string::npos)
      continue;
    const size_t data = block->find("data: ");
    ASSERT_NE(data, std::string::npos) << *block;
    versions.insert(
        json::parse(block->substr(data + 6, block->find('\n', data) - data - 6))["version"].get<uint64_t>());
  }
  EXPECT_EQ(versions, (std::set<uint64_t>{0, 1}));  // the state first, then the new version
}

class TransportTlsStartTest : public ::testing::Test {
 public:
  /// Starts mapfused with `flags`; the error ServerProcess reports when it exits before ready.
  static std::string StartFailure(const std::vector<std::string>& flags) {
    try {
      testing::ServerProcess server(flags);
    } catch (const std::runtime_error& e) {
      return e.what();
    }
    return "started";
  }
  Certificate certificate_;
};

TEST_F(TransportTlsStartTest, CertificateWithoutKeyIsABadConfiguration) {
  const std::string failure = StartFailure({"--tls-cert", certificate_.cert().string()});
  EXPECT_NE(failure.find("status 2"), std::string::npos) << failure;
  EXPECT_NE(failure.find("tls-key"), std::string::npos) << failure;
}

TEST_F(TransportTlsStartTest, MissingCertificateFileFailsAtStart) {
  const std::string failure = StartFailure(
      {"--tls-cert", (certificate_.dir() / "absent.pem").string(), "--tls-key", certificate_.key().string()});
  EXPECT_NE(failure.find("status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("cannot read the TLS certificate file"), std::string::npos) << failure;
}

TEST_F(TransportTlsStartTest, GarbageCertificateFailsAtStart) {
  const fs::path garbage = certificate_.dir() / "garbage.pem";
  std::ofstream(garbage) << "-----BEGIN CERTIFICATE-----\nnot base64 at all\n-----END CERTIFICATE-----\n";
  const std::string failure =
      StartFailure({"--tls-cert", garbage.string(), "--tls-key", certificate_.key().string()});
  EXPECT_NE(failure.find("status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("cannot use the TLS certificate file"), std::string::npos) << failure;
}

TEST_F(TransportTlsStartTest, KeyOfAnotherCertificateFailsAtStart) {
  const std::string failure = StartFailure(
      {"--tls-cert", certificate_.cert().string(), "--tls-key", certificate_.other_key().string()});
  EXPECT_NE(failure.find("status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("does not match the certificate"), std::string::npos) << failure;
}

TEST_F(TransportTlsStartTest, CertificateGivenAsKeyFailsAtStart) {
  const std::string failure =
      StartFailure({"--tls-cert", certificate_.cert().string(), "--tls-key", certificate_.cert().string()});
  EXPECT_NE(failure.find("status 1"), std::string::npos) << failure;
  EXPECT_NE(failure.find("cannot use the TLS key file"), std::string::npos) << failure;
}

// ---- connection and watcher caps --------------------------------------------------------------------

TEST(TransportLimitsTest, ConnectionsOverThePerAddressCapAreRefusedWhileOthersAreServed) {
  testing::ServerProcess server({"--max-connections-per-address", "4", "--max-connections", "8"});
  const uint16_t port = server.port();
  // One client holds its 4 connections with bodies that never finish.
  std::vector<std::unique_ptr<testing::TlsHttpClient>> slow;
  for (int i = 0; i < 4; ++i) {
    slow.push_back(std::make_unique<testing::TlsHttpClient>(port, From("127.0.0.5")));
    slow.back()->SendRaw(SlowBodyHead(port));
  }
  // Its fifth is refused at once, with a stable code...
  testing::TlsHttpClient fifth(port, From("127.0.0.5"));
  ExpectErrorCode(fifth.Get("/healthz"), 503, "too_many_connections");
  // ...while another client is answered.
  EXPECT_EQ(testing::TlsHttpClient(port, From("127.0.0.2")).Get("/healthz").status, 200);

  // A second client fills the total (8): now everyone new is refused.
  for (int i = 0; i < 4; ++i) {
    slow.push_back(std::make_unique<testing::TlsHttpClient>(port, From("127.0.0.6")));
    slow.back()->SendRaw(SlowBodyHead(port));
  }
  ExpectErrorCode(testing::TlsHttpClient(port, From("127.0.0.2")).Get("/healthz"), 503,
                  "too_many_connections");
  // One slow connection gone: its slot serves the next client.
  slow.pop_back();
  EXPECT_EQ(
      EventuallyOk([&] { return testing::TlsHttpClient(port, From("127.0.0.2")).Get("/healthz").status; }),
      200);
  EXPECT_TRUE(server.running());
}

// The attack of issue 9 with the default caps: one address floods slow bodies and event watchers;
// the server stays answerable for everyone else, and the flood gets clear refusals.
TEST(TransportLimitsTest, DefaultCapsKeepTheServerAnswerableUnderOneClientsFlood) {
  constexpr int kDefaultPerAddress = 64, kDefaultWatchersPerAddress = 16;
  testing::ServerProcess server;
  const uint16_t port = server.port();
  ASSERT_EQ(server.Client().Post("/v1/maps", R"({"name":"f","resolution_m":0.1})").status, 201);
  std::vector<std::unique_ptr<testing::TlsHttpClient>> flood;
  int watching = 0, watchers_refused = 0;
  for (int i = 0; i < kDefaultWatchersPerAddress + 4; ++i) {
    flood.push_back(std::make_unique<testing::TlsHttpClient>(port, From("127.0.0.13")));
    const int status = flood.back()->OpenEventStream("/v1/maps/1/events");
    watching += status == 200;
    watchers_refused += status == 503;
  }
  EXPECT_EQ(watching, kDefaultWatchersPerAddress);
  EXPECT_EQ(watchers_refused, 4);
  // The refused watchers' connections stay open too (keep-alive): fill the rest with slow bodies.
  for (int i = static_cast<int>(flood.size()); i < kDefaultPerAddress; ++i) {
    flood.push_back(std::make_unique<testing::TlsHttpClient>(port, From("127.0.0.13")));
    flood.back()->SendRaw(SlowBodyHead(port));
  }
  int refused = 0;
  for (int i = 0; i < 16; ++i) {
    testing::TlsHttpClient more(port, From("127.0.0.13"));
    const testing::HttpResponse r = more.Get("/healthz");
    refused += r.status == 503 && r.body.find("too_many_connections") != std::string::npos;
  }
  EXPECT_EQ(refused, 16);
  EXPECT_EQ(testing::TlsHttpClient(port, From("127.0.0.2")).Get("/healthz").status, 200);
  EXPECT_EQ(testing::TlsHttpClient(port, From("127.0.0.2")).OpenEventStream("/v1/maps/1/events"), 200);
}

TEST(TransportLimitsTest, SlowBodyIsClosedAndFreesItsSlot) {
  testing::ServerProcess server({"--max-connections-per-address", "1", "--read-header-timeout-s", "0.5",
                                 "--min-body-bytes-per-s", "1000"});
  const uint16_t port = server.port();
  testing::TlsHttpClient slow(port, From("127.0.0.7", 20));
  slow.SendRaw(SlowBodyHead(port));
  EXPECT_TRUE(slow.WaitForClose());  // 5 bytes in, 1 MB announced at >= 1000 B/s: dropped, not held 300 s
  EXPECT_EQ(
      EventuallyOk([&] { return testing::TlsHttpClient(port, From("127.0.0.7")).Get("/healthz").status; }),
      200);
  // Nothing of the cut-off request was created.
  EXPECT_EQ(json::parse(server.Client().Get("/v1/maps").body)["maps"].size(), 0u);
}

TEST(TransportLimitsTest, EventWatchersOverTheCapsAreRefused) {
  testing::ServerProcess server({"--max-event-watchers-per-address", "2", "--max-event-watchers", "3"});
  const uint16_t port = server.port();
  testing::HttpClient http = server.Client();
  ASSERT_EQ(http.Post("/v1/maps", R"({"name":"w","resolution_m":0.1})").status, 201);
  const std::string events = "/v1/maps/1/events";
  std::vector<std::unique_ptr<testing::TlsHttpClient>> watchers;
  auto watch = [&](const std::string& source) {
    watchers.push_back(std::make_unique<testing::TlsHttpClient>(port, From(source)));
    return watchers.back()->OpenEventStream(events);
  };
  EXPECT_EQ(watch("127.0.0.8"), 200);
  EXPECT_EQ(watch("127.0.0.8"), 200);
  {
    testing::TlsHttpClient third(port, From("127.0.0.8"));
    third.SendRaw("GET " + events + " HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n");
    ExpectErrorCode(third.ReadResponse(), 503, "too_many_watchers");
    // The refusal keeps the connection: an ordinary request on it is served.
    EXPECT_EQ(third.Get("/healthz").status, 200);
  }
  EXPECT_EQ(watch("127.0.0.9"), 200);  // another client, within the total
  {
    testing::TlsHttpClient over(port, From("127.0.0.10"));
    over.SendRaw("GET " + events + " HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: text/event-stream\r\n\r\n");
    ExpectErrorCode(over.ReadResponse(), 503, "too_many_watchers");  // the total
  }
  // The watchers still get events.
  ASSERT_EQ(http.Post("/v1/maps/1/scans", R"({"origin":[0,0,0.05],"points":[[1.05,0.05,0.05]]})").status,
            200);
  for (auto& watcher : watchers) {
    bool got_version_1 = false;
    while (!got_version_1) {
      const std::optional<std::string> block = watcher->NextEventBlock();
      ASSERT_TRUE(block);
      got_version_1 = block->find("\"version\":1") != std::string::npos;
    }
  }
  // A watcher gone frees its slot.
  watchers.pop_back();
  EXPECT_EQ(EventuallyOk([&] {
              testing::TlsHttpClient next(port, From("127.0.0.10"));
              return next.OpenEventStream(events);
            }),
            200);
}

TEST(TransportLimitsTest, WatcherThatDoesNotReadIsDroppedAndFreesItsSlot) {
  testing::ServerProcess server({"--event-write-timeout-s", "1", "--max-event-watchers-per-address", "1"});
  const uint16_t port = server.port();
  testing::HttpClient http = server.Client();
  ASSERT_EQ(http.Post("/v1/maps", R"({"name":"w","resolution_m":0.1})").status, 201);
  // A watcher with a tiny receive buffer that never reads.
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  const int small = 2048;
  ::setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &small, sizeof small);
  sockaddr_in local{}, remote{};
  local.sin_family = remote.sin_family = AF_INET;
  ::inet_pton(AF_INET, "127.0.0.12", &local.sin_addr);
  ::inet_pton(AF_INET, "127.0.0.1", &remote.sin_addr);
  remote.sin_port = htons(port);
  ASSERT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&local), sizeof local), 0);
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&remote), sizeof remote), 0);
  const std::string request = "GET /v1/maps/1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
  ASSERT_EQ(::send(fd, request.data(), request.size(), MSG_NOSIGNAL), static_cast<ssize_t>(request.size()));
  auto another_watcher_status = [&] {
    testing::TlsHttpClient next(port, From("127.0.0.12"));
    return next.OpenEventStream("/v1/maps/1/events");
  };
  ASSERT_EQ(another_watcher_status(), 503);  // the silent watcher holds the address's only slot
  // Versions whose events carry a 3 KB source each (a source over 4 KiB is left out of events), until
  // the stalled watcher's slot is free again.
  const std::string source = json{{"note", std::string(3000, 'x')}}.dump();
  int status = 503;
  for (int i = 0; i < 400 && status != 200; ++i) {
    const std::string scan = R"({"origin":[0,0,0.05],"source":)" + source + R"(,"points":[[)" +
                             std::to_string(1.05 + 0.1 * (i % 40)) + "," +
                             std::to_string(0.05 + 0.1 * (i / 40)) + ",0.05]]}";
    ASSERT_EQ(http.Post("/v1/maps/1/scans", scan).status, 200);
    if (i % 20 == 19) status = another_watcher_status();
  }
  if (status != 200) status = EventuallyOk(another_watcher_status);
  EXPECT_EQ(status, 200);
  EXPECT_TRUE(server.running());
  ::close(fd);
}

// The soak found every event feed cut 30 s (--event-write-timeout-s) after it opened: the write
// deadline was the stream's expiry, which also timed out the read that is always pending.
TEST(TransportLimitsTest, WatcherThatReadsOutlivesTheWriteTimeout) {
  testing::ServerProcess server({"--event-write-timeout-s", "1"});
  testing::HttpClient http = server.Client();
  ASSERT_EQ(http.Post("/v1/maps", R"({"name":"w","resolution_m":0.1})").status, 201);
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(fd, 0);
  sockaddr_in remote{};
  remote.sin_family = AF_INET;
  ::inet_pton(AF_INET, "127.0.0.1", &remote.sin_addr);
  remote.sin_port = htons(server.port());
  ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&remote), sizeof remote), 0);
  const std::string request = "GET /v1/maps/1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
  ASSERT_EQ(::send(fd, request.data(), request.size(), MSG_NOSIGNAL), static_cast<ssize_t>(request.size()));
  timeval timeout{10, 0};
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
  std::string received;
  auto read_until = [&](const std::string& needle) {
    char buffer[4096];
    while (received.find(needle) == std::string::npos) {
      const ssize_t n = ::recv(fd, buffer, sizeof buffer, 0);
      if (n <= 0) return false;  // closed (or 10 s without data)
      received.append(buffer, static_cast<size_t>(n));
    }
    return true;
  };
  ASSERT_TRUE(read_until("\r\n\r\n"));
  std::this_thread::sleep_for(std::chrono::milliseconds(3500));  // over three write timeouts, idle
  ASSERT_EQ(http.Post("/v1/maps/1/scans", R"({"origin":[0,0,0.05],"points":[[1.05,0.05,0.05]]})").status, 200);
  EXPECT_TRUE(read_until("\"version\":1")) << "the feed was closed: " << received;
  ::close(fd);
}

TEST(TransportLimitsTest, OpenFileLimitIsRaisedToTheHardLimitAtStart) {
  rlimit original{};
  ASSERT_EQ(getrlimit(RLIMIT_NOFILE, &original), 0);
  if (original.rlim_max != RLIM_INFINITY && original.rlim_max <= 512) GTEST_SKIP() << "hard limit too low";
  rlimit low = original;
  low.rlim_cur = 512;
  ASSERT_EQ(setrlimit(RLIMIT_NOFILE, &low), 0);
  std::optional<testing::ServerProcess> server;
  try {
    server.emplace(std::vector<std::string>{});
  } catch (...) {
    setrlimit(RLIMIT_NOFILE, &original);
    throw;
  }
  ASSERT_EQ(setrlimit(RLIMIT_NOFILE, &original), 0);
  EXPECT_NE(server->stderr_text().find("raised the open-file limit from 512 to"), std::string::npos)
      << server->stderr_text();
  std::ifstream limits("/proc/" + std::to_string(server->pid()) + "/limits");
  std::string line;
  while (std::getline(limits, line)) {
    if (line.rfind("Max open files", 0) != 0) continue;
    std::istringstream fields(line.substr(14));
    std::string soft, hard;
    fields >> soft >> hard;
    EXPECT_EQ(soft, hard) << line;
  }
}

TEST(TransportLimitsTest, HelpDocumentsEachTransportLimitWithItsDefault) {
  FILE* pipe = ::popen((std::string(MAPFUSE_MAPFUSED_PATH) + " --help").c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string help;
  char chunk[4096];
  while (const size_t n = std::fread(chunk, 1, sizeof chunk, pipe)) help.append(chunk, n);
  ASSERT_EQ(::pclose(pipe), 0);
  for (const char* option :
       {"--tls-cert", "--tls-key", "--max-connections", "--max-connections-per-address",
        "--min-body-bytes-per-s", "--max-event-watchers", "--max-event-watchers-per-address",
        "--event-write-timeout-s", "--shutdown-timeout-s"}) {
    EXPECT_NE(help.find(option), std::string::npos) << option;
  }
  EXPECT_NE(help.find("(=1024)"), std::string::npos) << help;  // max-connections
  EXPECT_NE(help.find("(=64)"), std::string::npos) << help;    // per address
  EXPECT_NE(help.find("(=256)"), std::string::npos) << help;   // watchers
}

// ---- shutdown ---------------------------------------------------------------------------------------

TEST(TransportShutdownTest, SlowClientsDoNotHoldTheShutdownPastItsTimeout) {
  testing::ServerProcess server({"--shutdown-timeout-s", "1"});
  const uint16_t port = server.port();
  testing::TlsHttpClient slow_body(port, From("127.0.0.11"));
  slow_body.SendRaw(SlowBodyHead(port));
  testing::HttpClient http = server.Client();
  ASSERT_EQ(http.Post("/v1/maps", R"({"name":"s","resolution_m":0.1})").status, 201);
  testing::TlsHttpClient watcher(port, From("127.0.0.11"));
  ASSERT_EQ(watcher.OpenEventStream("/v1/maps/1/events"), 200);
  ::kill(server.pid(), SIGTERM);
  EXPECT_TRUE(slow_body.WaitForClose());
  while (watcher.NextEventBlock()) {
  }
  EXPECT_EQ(server.Terminate(), 0);  // SIGKILL (137) if it had not exited within 30 s
}

TEST(TransportShutdownTest, HandlerStillRunningAtTheTimeoutIsAnswered503AndTheProcessExits) {
  testing::ServerProcess server({"--shutdown-timeout-s", "0.1"});
  testing::HttpClient http = server.Client();
  ASSERT_EQ(http.Post("/v1/maps", R"({"name":"busy","resolution_m":0.05})").status, 201);
  // A scan that takes a second or more to fuse even on an idle machine: 100 000 rays of 8 m at 5 cm
  // through fresh space (32 M voxel steps, over a million new leaves).
  constexpr int kRays = 100000;
  constexpr float kRadiusM = 8;
  core::Points3f sphere;
  for (int i = 0; i < kRays; ++i) {
    const float z = 1 - 2 * (i + 0.5f) / kRays, r = std::sqrt(1 - z * z), phi = 2.399963f * i;
    sphere.emplace_back(kRadiusM * r * std::cos(phi), kRadiusM * r * std::sin(phi), kRadiusM * z);
  }
  const std::string body = MapfusedTest::Floats(sphere);
  std::thread terminate([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(150));  // the body is in, the handler runs
    ::kill(server.pid(), SIGTERM);
  });
  testing::HttpClient busy(server.port(), 60);
  const testing::HttpResponse r =
      busy.Post("/v1/maps/1/scans?origin=0,0,0", body, "application/octet-stream");
  terminate.join();
  ExpectErrorCode(r, 503, "shutting_down");
  EXPECT_EQ(r.Header("connection"), "close");
  EXPECT_EQ(server.Terminate(), 0);  // SIGKILL (137) if it had not exited within 30 s
  // The database opens again, with the scan either wholly there or not at all.
  server.Restart();
  const json map = json::parse(server.Client().Get("/v1/maps/1").body);
  EXPECT_LE(map["version"].get<int>(), 1);
}

}  // namespace
}  // namespace mapfuse::e2e
