// HTTP/1.1 session, after Boost.Beast's example/advanced/server: one strand per connection, one
// request at a time (pipelined requests wait in the buffer, which also pauses reading), handlers on
// the worker pool so a large insertion never blocks the io threads.
//
// Phases of a connection, each with its own deadline on the stream:
//   [TLS: telling TLS from plain HTTP, and the TLS handshake, from accept]  read_header_timeout_s
//   idle (keep-alive, waiting for the next request's first byte)  keep_alive_timeout_s
//   reading the header (from the first byte; on a new connection from accept)  read_header_timeout_s
//   [writing "100 Continue"]  write_timeout_s
//   reading the body  read_body_timeout_s, and once read_header_timeout_s has passed, at least
//     min_body_bytes_per_s on average (a slow client must not hold its connection slot for long)
//   handling (worker pool, no deadline: a handler is never interrupted; at the shutdown deadline
//     the client gets 503 shutting_down and the handler's late response is dropped)
//   writing the response  write_timeout_s
// After an error response the connection is closed the "lingering" way: stop sending, discard what
// the client still sends for a moment, then close, so it reads the response instead of a reset. Over
// TLS, closing sends close_notify and waits as long for the client's.
//
// The session is a template over its transport (stream_types.h: plain TCP or TLS); when it hands the
// connection to a WebSocket or event-stream session it moves the whole stream, TLS state included.
// On a TLS port a TlsDetector looks at the first bytes: a ClientHello starts an HttpSession<TlsStream>,
// anything else an HttpSession<PlainStream> that answers each request 400 tls_required.
#include "http_session.h"

#include <algorithm>
#include <boost/asio/dispatch.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/ssl/error.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/core/detect_ssl.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket/rfc6455.hpp>
#include <cctype>
#include <charconv>
#include <chrono>
#include <cstdio>
#include <optional>
#include <string>
#include <string_view>
#include <utility>

#include "connection_limits.h"
#include "event_stream_session.h"
#include "mapfuse/api/api.h"
#include "mapfuse/api/http.h"
#include "stream_types.h"
#include "tls.h"
#include "websocket_session.h"

namespace mapfuse::server {
namespace {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
using tcp = asio::ip::tcp;
using Clock = std::chrono::steady_clock;

constexpr size_t kReadChunkBytes = 64 << 10;
constexpr size_t kQuickBodyBytes = 4 << 10;  // a few hundred points
constexpr auto kLingerTime = std::chrono::seconds(2);
// To write the 503 shutting_down answer at the shutdown deadline: the process is about to exit.
constexpr double kShutdownAnswerTimeoutS = 1;
constexpr std::string_view kContinue = "HTTP/1.1 100 Continue\r\n\r\n";

Clock::duration Seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}


/// The API's error body, for errors the server answers itself.
api::Response ErrorResponse(int status, std::string_view code, std::string_view message) {
  api::Response response;
  response.status = status;
  response.content_type = "application/json";
  response.body = R"({"error":{"code":)";
  AppendJsonString(response.body, code);
  response.body += R"(,"message":)";
  AppendJsonString(response.body, message);
  response.body += "}}";
  return response;
}

bool HeaderValueIsSafe(std::string_view text) {
  return text.find_first_of(std::string_view("\r\n\0", 3)) == std::string_view::npos;
}

// Headers the server writes itself from the message framing; an API handler cannot set them.
bool IsFramingHeader(beast::string_view name) {
  return beast::iequals(name, "content-length") || beast::iequals(name, "transfer-encoding") ||
         beast::iequals(name, "connection") || beast::iequals(name, "server");
}

// The request target as logged: the value of an access_token parameter (the event feed's token,
// EventSource cannot send headers) replaced, so the log holds no credential.
std::string RedactedTarget(std::string_view target) {
  std::string out(target);
  const size_t query = out.find('?');
  if (query == std::string::npos) return out;
  for (size_t at = query; at != std::string::npos && at < out.size(); at = out.find('&', at + 1)) {
    constexpr std::string_view kKey = "access_token=";
    if (out.compare(at + 1, kKey.size(), kKey) != 0) continue;
    const size_t value = at + 1 + kKey.size();
    const size_t end = std::min(out.find('&', value), out.size());
    out.replace(value, end - value, "REDACTED");
  }
  return out;
}

// Errors meaning the peer went away or the connection ended without a request to answer.
bool IsDisconnect(const beast::error_code& ec) {
  return ec == http::error::end_of_stream || ec == http::error::partial_message || ec == asio::error::eof ||
         ec == asio::error::connection_reset || ec == asio::error::broken_pipe ||
         ec == asio::error::connection_aborted || ec == asio::error::not_connected ||
         ec == asio::ssl::error::stream_truncated;
}

/// "ip" and "ip:port" ("[ip]:port" for IPv6) of the peer, "-" if unknown.
void DescribePeer(const tcp::socket& socket, std::string* ip, std::string* ip_port) {
  beast::error_code ec;
  const tcp::endpoint peer = socket.remote_endpoint(ec);
  if (ec) {
    *ip = *ip_port = "-";
    return;
  }
  *ip = peer.address().to_string();
  *ip_port = (peer.address().is_v6() ? "[" + *ip + "]" : *ip) + ":" + std::to_string(peer.port());
}

template <class Stream>
class HttpSession final : public Connection, public std::enable_shared_from_this<HttpSession<Stream>> {
 public:
  /// `buffer` holds bytes already read from the connection (by the TLS detector). With
  /// `refuse_plain`, a plain-HTTP connection to a TLS port: every request is answered 400.
  HttpSession(Stream&& stream, beast::flat_buffer&& buffer, Slot slot, SharedState& state, bool refuse_plain)
      : state_(state),
        executor_(stream.get_executor()),
        stream_(std::move(stream)),
        buffer_(std::move(buffer)),
        slot_(std::move(slot)),
        refuse_plain_(refuse_plain) {
    beast::error_code ec;
    Lowest().socket().set_option(tcp::no_delay(true), ec);
    DescribePeer(Lowest().socket(), &remote_ip_, &remote_);
    client_key_ = ClientKey(remote_ip_);
  }

  ~HttpSession() override {
    if (registered_) state_.connections.Remove(this);
  }

  void Start() {
    if (!state_.connections.Add(this, this->weak_from_this())) return;  // shutting down: closes here
    registered_ = true;
    asio::dispatch(executor_, [self = this->shared_from_this()] {
      if constexpr (kIsTls<Stream>) {
        self->Handshake();
      } else {
        self->ReadRequest(/*first=*/true);
      }
    });
  }

  void Shutdown() override {
    asio::post(executor_, [self = this->shared_from_this()] { self->OnShutdown(); });
  }

  /// At the shutdown deadline: a request still in its handler is answered 503 shutting_down now;
  /// anything else is closed.
  void Close() override {
    asio::post(executor_, [self = this->shared_from_this()] {
      if (self->phase_ == Phase::kHandling) return self->AnswerShuttingDown();
      self->CloseNow();
    });
  }

 private:
  using std::enable_shared_from_this<HttpSession<Stream>>::shared_from_this;

  enum class Phase {
    kNew,
    kHandshake,
    kIdle,
    kReadingHeader,
    kContinue,
    kReadingBody,
    kHandling,
    kWriting,
    kLingering,
    kClosed
  };

  // The TCP layer, where the timeouts and the socket are.
  beast::tcp_stream& Lowest() { return beast::get_lowest_layer(stream_); }

  // ---- TLS -----------------------------------------------------------------------------------

  // The TLS handshake, bounded like a request header. The bytes the detector read are the
  // ClientHello's first.
  void Handshake() {
    if constexpr (kIsTls<Stream>) {
      phase_ = Phase::kHandshake;
      Lowest().expires_after(Seconds(state_.options.read_header_timeout_s));
      stream_.async_handshake(asio::ssl::stream_base::server, buffer_.data(),
                              [self = shared_from_this()](beast::error_code ec, size_t used) {
                                if (ec) {
                                  self->LogDebug("TLS handshake failed: " + ec.message());
                                  return self->CloseNow();
                                }
                                self->buffer_.consume(used);
                                self->ReadRequest(/*first=*/true);
                              });
    }
  }

  // ---- reading -------------------------------------------------------------------------------

  void ReadRequest(bool first) {
    if (stopping_) return CloseNow();
    parser_.emplace();
    parser_->body_limit(state_.options.max_body_bytes);
    parser_->header_limit(state_.options.max_header_bytes);
    method_.clear();
    target_.clear();
    version_ = 11;
    keep_alive_ = false;
    close_after_write_ = false;
    request_id_.clear();
    route_ = "none";
    request_bytes_ = 0;
    if (first || buffer_.size() > 0) return ReadHeader();
    phase_ = Phase::kIdle;
    Lowest().expires_after(Seconds(state_.options.keep_alive_timeout_s));
    stream_.async_read_some(buffer_.prepare(kReadChunkBytes),
                            [self = shared_from_this()](beast::error_code ec, size_t n) {
                              if (ec) return self->OnReadError(ec);
                              self->buffer_.commit(n);
                              self->ReadHeader();
                            });
  }

  void ReadHeader() {
    phase_ = Phase::kReadingHeader;
    start_ = Clock::now();
    Lowest().expires_after(Seconds(state_.options.read_header_timeout_s));
    http::async_read_header(
        stream_, buffer_, *parser_,
        [self = shared_from_this()](beast::error_code ec, size_t) { self->OnHeader(ec); });
  }

  void OnHeader(beast::error_code ec) {
    if (ec == http::error::body_limit) {  // Content-Length over the limit: refuse before the body
      CaptureRequestLine();
      return RespondTooLarge();
    }
    if (ec) return OnReadError(ec);
    CaptureRequestLine();
    if (refuse_plain_) {
      status_ = 400;
      return RespondError(ErrorResponse(
          400, "tls_required", "this port serves HTTPS only (TLS is required): use https:// or wss://"));
    }
    if (parser_->is_done()) return OnRequest();
    const auto& header = parser_->get();
    if (header.version() >= 11 && beast::iequals(header[http::field::expect], "100-continue")) {
      phase_ = Phase::kContinue;
      Lowest().expires_after(Seconds(state_.options.write_timeout_s));
      asio::async_write(stream_, asio::buffer(kContinue.data(), kContinue.size()),
                        [self = shared_from_this()](beast::error_code write_ec, size_t) {
                          if (write_ec) return self->OnReadError(write_ec);
                          self->ReadBody();
                        });
      return;
    }
    ReadBody();
  }

  void ReadBody() {
    phase_ = Phase::kReadingBody;
    body_start_ = Clock::now();
    body_bytes_read_ = 0;
    ReadSomeBody();
  }

  // The body in pieces, each with the deadline the bytes so far earn (BodyDeadline()).
  void ReadSomeBody() {
    Lowest().expires_at(BodyDeadline());
    http::async_read_some(stream_, buffer_, *parser_,
                          [self = shared_from_this()](beast::error_code ec, size_t n) {
                            if (ec == http::error::body_limit) return self->RespondTooLarge();
                            if (ec) return self->OnReadError(ec);
                            self->body_bytes_read_ += n;
                            if (self->parser_->is_done()) return self->OnRequest();
                            self->ReadSomeBody();
                          });
  }

  // read_body_timeout_s for the whole body; within it, after a grace of read_header_timeout_s, the
  // next byte is due when the average rate would fall below min_body_bytes_per_s.
  Clock::time_point BodyDeadline() const {
    const Clock::time_point whole = body_start_ + Seconds(state_.options.read_body_timeout_s);
    const uint64_t rate = state_.options.min_body_bytes_per_s;
    if (rate == 0) return whole;
    const double earned_s = state_.options.read_header_timeout_s +
                            static_cast<double>(body_bytes_read_ + 1) / static_cast<double>(rate);
    return std::min(whole, body_start_ + Seconds(earned_s));
  }

  void CaptureRequestLine() {
    const auto& header = parser_->get();
    method_.assign(header.method_string().data(), header.method_string().size());
    target_.assign(header.target().data(), header.target().size());
    version_ = header.version();
    const auto incoming_id = header["X-Request-Id"];
    request_id_ = state_.logger.RequestId(std::string_view(incoming_id.data(), incoming_id.size()));
  }

  void OnReadError(beast::error_code ec) {
    if (parser_ && method_.empty()) CaptureRequestLine();  // for the log, when the request line parsed
    if (ec == asio::error::operation_aborted || phase_ == Phase::kClosed) return CloseNow();  // our own close
    if (ec == beast::error::timeout) {  // the stream has closed the socket already
      if (phase_ == Phase::kReadingBody) {
        state_.logger.Log(LogLevel::kInfo, remote_ + " " + method_ + " " + RedactedTarget(target_) +
                                               ": request body too slow or timed out after " +
                                               std::to_string(body_bytes_read_) +
                                               " bytes; connection closed");
      } else {
        LogDebug(phase_ == Phase::kIdle ? "idle connection timed out" : "timed out reading a request");
      }
      return CloseNow();
    }
    if (IsDisconnect(ec)) {
      LogDebug("peer closed the connection");
      return CloseNow();
    }
    if (ec == http::error::header_limit) {
      return RespondError(ErrorResponse(
          431, "headers_too_large",
          "request header exceeds " + std::to_string(state_.options.max_header_bytes) + " bytes"));
    }
    if (ec == http::error::bad_version && HasHttpVersion()) {  // Beast serves only 1.0 and 1.1
      version_ = 11;
      return RespondError(
          ErrorResponse(505, "http_version_not_supported", "only HTTP/1.0 and HTTP/1.1 are served"));
    }
    if (ec.category() == http::make_error_code(http::error::bad_target).category()) {
      return RespondError(ErrorResponse(400, "bad_request", "malformed HTTP request: " + ec.message()));
    }
    LogDebug("read failed: " + ec.message());
    CloseNow();
  }

  // Whether the unparsed request line ends in a well-formed "HTTP/d.d" (then a bad version is one we
  // do not serve, not garbage).
  bool HasHttpVersion() const {
    const auto data = buffer_.cdata();
    const std::string_view text(static_cast<const char*>(data.data()), data.size());
    const size_t end = text.find("\r\n");
    if (end == std::string_view::npos || end < 9) return false;
    const std::string_view version = text.substr(end - 9, 9);  // " HTTP/d.d"
    return version.substr(0, 6) == " HTTP/" && std::isdigit(static_cast<unsigned char>(version[6])) &&
           version[7] == '.' && std::isdigit(static_cast<unsigned char>(version[8]));
  }

  // ---- handling ------------------------------------------------------------------------------

  void OnRequest() {
    http::request<http::string_body> message = parser_->release();
    parser_.reset();
    keep_alive_ = message.keep_alive();
    head_ = message.method() == http::verb::head;

    api::Request request;
    request.method = method_;
    std::string_view target = target_;
    // Absolute form ("http://host/path", RFC 7230 5.3.2) is answered like its path.
    if (const size_t scheme = target.find("://"); scheme != std::string_view::npos && target.front() != '/') {
      const size_t path = target.find('/', scheme + 3);
      target = path == std::string_view::npos ? std::string_view("/") : target.substr(path);
    }
    if (target.empty() || target.front() != '/') {
      return RespondKeepingAlive(ErrorResponse(400, "bad_request", "request target must be a path"));
    }
    const size_t question = target.find('?');
    std::optional<std::string> path = api::DecodePercent(std::string(target.substr(0, question)), false);
    if (!path) return RespondKeepingAlive(ErrorResponse(400, "bad_request", "bad percent-encoding in path"));
    request.path = std::move(*path);
    if (question != std::string_view::npos) {
      auto query = api::ParseQuery(std::string(target.substr(question + 1)));
      if (!query)
        return RespondKeepingAlive(ErrorResponse(400, "bad_request", "bad percent-encoding in query"));
      request.query = std::move(*query);
    }
    for (const auto& field : message) {
      std::string name(field.name_string().data(), field.name_string().size());
      for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      auto [it, inserted] =
          request.headers.try_emplace(std::move(name), field.value().data(), field.value().size());
      if (!inserted) {  // repeated field: one value, comma-separated (RFC 7230 3.2.2)
        it->second += ", ";
        it->second.append(field.value().data(), field.value().size());
      }
    }
    request.body = std::move(message.body());
    request.remote = remote_ip_;
    route_ = state_.api.RouteOf(request);           // metrics and logs (H6)
    request.headers["x-request-id"] = request_id_;  // what the response echoes
    request_bytes_ = request.body.size();

    if (api::Api::IsStreamRequest(request) && websocket::is_upgrade(message)) return Upgrade(request);
    if (api::Api::IsEventRequest(request)) return OpenEvents(request);

    phase_ = Phase::kHandling;
    ++state_.handlers_running;
    if (IsQuick(request)) {
      // Small queries answer in microseconds: two thread hops would cost more than the work.
      api::Response response = Handle(request);
      --state_.handlers_running;
      return WriteResponse(std::move(response));
    }
    asio::post(state_.workers, [self = shared_from_this(), request = std::move(request)]() mutable {
      api::Response response = self->Handle(request);
      --self->state_.handlers_running;
      asio::post(self->executor_,
                 [self, response = std::move(response)]() mutable { self->OnHandled(std::move(response)); });
    });
  }

  void OnHandled(api::Response&& response) {
    if (answered_shutting_down_) {  // the client has had its 503 at the shutdown deadline
      status_ = response.status;
      LogRequest(0, "response dropped: answered 503 shutting_down before the handler finished");
      return;
    }
    WriteResponse(std::move(response));
  }

  // The shutdown deadline has come while the handler runs: the client is told now (the process
  // exits soon after) instead of waiting for a handler that may be cancelled or cut off.
  void AnswerShuttingDown() {
    answered_shutting_down_ = true;
    keep_alive_ = false;
    WriteResponse(ErrorResponse(503, "shutting_down",
                                "the server shut down before this request finished; it may or may not "
                                "have taken effect: check, then retry"),
                  kShutdownAnswerTimeoutS);
  }

  // GET /v1/maps/{id}/stream with an upgrade: the API decides (auth, map, subprotocol); on yes the
  // socket moves to a WebSocket session and this HTTP session ends.
  void Upgrade(const api::Request& request) {
    auto ws = MakeWebSocketSession(state_, remote_);
    api::Api::StreamOpen open = state_.api.OpenStream(request, AsSink(ws));
    if (open.rejection) {
      keep_alive_ = false;
      return WriteResponse(std::move(*open.rejection));
    }
    status_ = 101;
    LogRequest(0, "upgraded to a stream");
    phase_ = Phase::kClosed;
    handed_over_ = true;
    StartWebSocketSession(ws, std::move(stream_), std::move(slot_), request, std::move(open.connection));
  }

  // GET /v1/maps/{id}/events: the API checks and subscribes; on yes the socket moves to an event
  // stream session (it writes the header itself) and this HTTP session ends.
  void OpenEvents(const api::Request& request) {
    auto events = MakeEventStreamSession(state_, remote_, executor_);
    api::Api::EventsOpen open = state_.api.OpenEvents(request, AsEventSink(events));
    if (open.rejection) return RespondKeepingAlive(std::move(*open.rejection));
    SlotCounter::Refusal refusal{};
    Slot watcher = state_.watcher_slots->TryAcquire(client_key_, &refusal);
    if (!watcher) {
      open.subscription.reset();
      const bool mine = refusal == SlotCounter::Refusal::kPerClient;
      api::Response busy = ErrorResponse(
          503, "too_many_watchers",
          mine ? "this client already watches " + std::to_string(state_.watcher_slots->max_per_client()) +
                     " event streams (the per-address limit)"
               : "the server already serves " + std::to_string(state_.watcher_slots->max_total()) +
                     " event streams (the total limit)");
      busy.headers.emplace_back("Retry-After", "5");
      return RespondKeepingAlive(std::move(busy));
    }
    status_ = 200;
    LogRequest(0, "event stream");
    phase_ = Phase::kClosed;
    handed_over_ = true;
    StartEventStreamSession(events, std::move(stream_), std::move(slot_), std::move(watcher),
                            std::move(open.subscription));
  }

  // Requests that are cheap by construction and run on the io thread: health, readiness, and point, ray and
  // segment queries with small bodies (their work is bounded by the body).
  static bool IsQuick(const api::Request& request) {
    if (request.method == "GET" && (request.path == "/healthz" || request.path == "/readyz")) return true;
    if (request.method != "POST" || request.body.size() > kQuickBodyBytes) return false;
    const std::string_view path = request.path;
    return path.rfind("/v1/maps/", 0) == 0 &&
           (path.ends_with("/query/points") || path.ends_with("/query/segments"));
  }

  // On a worker thread: touches only the (thread-safe) API and logger.
  api::Response Handle(const api::Request& request) noexcept {
    try {
      return state_.api.Handle(request);
    } catch (const std::exception& e) {
      state_.logger.Log(LogLevel::kError,
                        "handler threw for " + request.method + " " + request.path + ": " + e.what(),
                        request.Header("x-request-id"));
    } catch (...) {
      state_.logger.Log(LogLevel::kError, "handler threw for " + request.method + " " + request.path,
                        request.Header("x-request-id"));
    }
    return ErrorResponse(500, "internal", "internal server error");
  }

  // ---- writing -------------------------------------------------------------------------------

  void RespondTooLarge() {
    RespondError(ErrorResponse(
        413, "payload_too_large",
        "request body exceeds the limit of " + std::to_string(state_.options.max_body_bytes) + " bytes"));
  }

  // An error that leaves the connection unusable (bad framing, too large): answer, then close.
  void RespondError(api::Response response) {
    keep_alive_ = false;
    close_after_write_ = true;
    head_ = false;
    parser_.reset();
    WriteResponse(std::move(response));
  }

  // An error in a well-framed request: the connection can carry on.
  void RespondKeepingAlive(api::Response response) { WriteResponse(std::move(response)); }

  void WriteResponse(api::Response&& from_api, double timeout_s = 0) {
    if (phase_ == Phase::kClosed) {  // force-closed while the handler ran
      status_ = from_api.status;
      LogRequest(0, "connection closed before the response");
      return;
    }
    int status = from_api.status;
    if (status < 100 || status > 599) {
      state_.logger.Log(LogLevel::kError, "handler returned HTTP status " + std::to_string(status));
      from_api = ErrorResponse(500, "internal", "internal server error");
      status = 500;
    }
    status_ = status;
    const bool no_body = status / 100 == 1 || status == 204 || status == 304;
    response_ = {};
    response_.version(version_);
    response_.result(static_cast<unsigned>(status));
    response_.set(http::field::server, state_.server_header);
    if (!no_body && !from_api.content_type.empty() && HeaderValueIsSafe(from_api.content_type)) {
      response_.set(http::field::content_type, from_api.content_type);
    }
    for (const auto& [name, value] : from_api.headers) {
      if (IsFramingHeader(name) || name.empty() || !HeaderValueIsSafe(name) || !HeaderValueIsSafe(value)) {
        state_.logger.Log(LogLevel::kWarn,
                          "dropped response header '" + name + "' for " + method_ + " " + RedactedTarget(target_));
        continue;
      }
      response_.insert(name, value);
    }
    if (request_id_.empty()) request_id_ = state_.logger.RequestId({});  // no request line parsed
    response_.set("X-Request-Id", request_id_);
    log_detail_ = std::move(from_api.log_detail);
    if (no_body) from_api.body.clear();
    response_.body() = std::move(from_api.body);
    response_.keep_alive(keep_alive_ && !stopping_ && !close_after_write_);
    if (!no_body) response_.prepare_payload();  // 1xx, 204, 304: no Content-Length (RFC 7230 3.3.2)
    body_bytes_ = response_.body().size();
    if (head_) {  // same header as GET, no body
      response_.body().clear();
      body_bytes_ = 0;
    }

    phase_ = Phase::kWriting;
    Lowest().expires_after(Seconds(timeout_s > 0 ? timeout_s : state_.options.write_timeout_s));
    http::async_write(stream_, response_,
                      [self = shared_from_this()](beast::error_code ec, size_t) { self->OnWrite(ec); });
  }

  void OnWrite(beast::error_code ec) {
    LogRequest(ec ? 0 : body_bytes_, ec ? std::string_view("write failed: ") : std::string_view(), ec);
    if (ec) return CloseNow();
    const bool keep_alive = response_.keep_alive();
    response_ = {};  // release the body now, not at the next response
    if (close_after_write_) return LingerThenClose();
    if (!keep_alive || stopping_ || answered_shutting_down_) {
      if constexpr (kIsTls<Stream>) return CloseTls();
      beast::error_code ignored;
      Lowest().socket().shutdown(tcp::socket::shutdown_send, ignored);
      phase_ = Phase::kClosed;
      slot_ = {};
      return;  // the socket closes with the session, now
    }
    ReadRequest(/*first=*/false);
  }

  // ---- closing -------------------------------------------------------------------------------

  void LingerThenClose() {
    if constexpr (kIsTls<Stream>) return CloseTls();
    phase_ = Phase::kLingering;
    beast::error_code ignored;
    Lowest().socket().shutdown(tcp::socket::shutdown_send, ignored);
    buffer_.clear();
    Lowest().expires_after(kLingerTime);
    Drain();
  }

  // TLS's orderly close: close_notify, then the client's (or kLingerTime), then the socket.
  void CloseTls() {
    if constexpr (kIsTls<Stream>) {
      phase_ = Phase::kLingering;
      buffer_.clear();
      Lowest().expires_after(kLingerTime);
      stream_.async_shutdown([self = shared_from_this()](beast::error_code) { self->CloseNow(); });
    }
  }

  void Drain() {
    stream_.async_read_some(buffer_.prepare(kReadChunkBytes),
                            [self = shared_from_this()](beast::error_code ec, size_t n) {
                              if (ec) return self->CloseNow();
                              self->buffer_.commit(n);
                              self->buffer_.consume(self->buffer_.size());
                              self->Drain();
                            });
  }

  void OnShutdown() {
    stopping_ = true;
    switch (phase_) {
      case Phase::kHandshake:
      case Phase::kIdle:
      case Phase::kReadingHeader:
      case Phase::kLingering:
        return CloseNow();    // nothing acknowledged is lost; a partial header is dropped
      case Phase::kNew:       // ReadRequest() sees stopping_
      case Phase::kContinue:  // the header is in: read, handle and answer with Connection: close
      case Phase::kReadingBody:
      case Phase::kHandling:
      case Phase::kWriting:
      case Phase::kClosed:
        return;
    }
  }

  void CloseNow() {
    if (handed_over_) return;  // the stream now belongs to a WebSocket or event-stream session
    slot_ = {};
    if (phase_ == Phase::kClosed && !Lowest().socket().is_open()) return;
    phase_ = Phase::kClosed;
    beast::error_code ignored;
    Lowest().socket().shutdown(tcp::socket::shutdown_both, ignored);
    Lowest().close();
  }

  // ---- logging -------------------------------------------------------------------------------

  // Counts the exchange in the metrics and writes its request line (Logger::LogRequest), after an
  // error line with the API's reason for a 5xx.
  void LogRequest(size_t bytes, std::string_view note, beast::error_code ec = {}) {
    const double latency_s = std::chrono::duration<double>(Clock::now() - start_).count();
    if (request_id_.empty()) request_id_ = state_.logger.RequestId({});
    state_.api.metrics().ObserveRequest({method_, route_, status_, latency_s, request_bytes_, bytes});
    if (!log_detail_.empty()) {
      state_.logger.Log(LogLevel::kError, method_ + " " + RedactedTarget(target_) + " failed: " + log_detail_, request_id_);
      log_detail_.clear();
    }
    if (!state_.logger.Enabled(LogLevel::kInfo)) return;
    std::string full_note(note);
    if (ec) full_note += ec.message();
    state_.logger.LogRequest({remote_, method_, RedactedTarget(target_), route_, request_id_, status_, latency_s * 1e3,
                              request_bytes_, bytes, full_note},
                             log_line_);
  }

  void LogDebug(std::string_view what) {
    if (!state_.logger.Enabled(LogLevel::kDebug)) return;
    std::string line = remote_;
    line += ": ";
    line += what;
    state_.logger.Log(LogLevel::kDebug, line);
  }

  SharedState& state_;
  const asio::any_io_executor executor_;  // the connection's strand; copied once, read from any thread
  Stream stream_;                         // moved out (handed_over_) on an upgrade or an event stream
  beast::flat_buffer buffer_;
  Slot slot_;  // this connection's place under the connection caps; freed at close or moved on
  const bool refuse_plain_;
  std::string client_key_;  // remote_ip_ as counted by the caps
  std::optional<http::request_parser<http::string_body>> parser_;
  http::response<http::string_body> response_;
  std::string remote_ip_;  // for api::Request::remote
  std::string remote_;     // "ip:port", for logs
  std::string log_line_;   // reused for every request line

  // The current exchange.
  std::string method_;
  std::string target_;
  unsigned version_ = 11;
  bool keep_alive_ = false;
  bool head_ = false;
  bool close_after_write_ = false;
  int status_ = 0;
  size_t body_bytes_ = 0;
  std::string request_id_;      // X-Request-Id: the client's if well formed, else made by the logger
  std::string route_ = "none";  // the API's route pattern, for metrics
  size_t request_bytes_ = 0;
  std::string log_detail_;  // the API's reason for a 5xx, for the error line
  Clock::time_point start_ = Clock::now();
  Clock::time_point body_start_ = Clock::now();
  uint64_t body_bytes_read_ = 0;

  Phase phase_ = Phase::kNew;
  bool stopping_ = false;
  bool registered_ = false;
  bool handed_over_ = false;
  bool answered_shutting_down_ = false;
};

// On a TLS port: reads the first bytes (beast::async_detect_ssl) to tell a TLS ClientHello from
// plain text, then starts the matching session. Bounded by read_header_timeout_s; not registered
// for shutdown (it lives at most that long, and dies with the io context).
class TlsDetector final : public std::enable_shared_from_this<TlsDetector> {
 public:
  TlsDetector(tcp::socket&& socket, Slot slot, SharedState& state)
      : state_(state), stream_(std::move(socket)), slot_(std::move(slot)) {}

  void Start() {
    stream_.expires_after(Seconds(state_.options.read_header_timeout_s));
    beast::async_detect_ssl(stream_, buffer_, [self = shared_from_this()](beast::error_code ec, bool tls) {
      self->OnDetect(ec, tls);
    });
  }

 private:
  void OnDetect(beast::error_code ec, bool tls) {
    if (ec) return;  // closed or timed out before a byte: nothing to answer; the socket closes here
    if (tls) {
      std::make_shared<HttpSession<TlsStream>>(TlsStream(std::move(stream_), state_.tls->native()),
                                               std::move(buffer_), std::move(slot_), state_,
                                               /*refuse_plain=*/false)
          ->Start();
    } else {
      std::make_shared<HttpSession<PlainStream>>(std::move(stream_), std::move(buffer_), std::move(slot_),
                                                 state_, /*refuse_plain=*/true)
          ->Start();
    }
  }

  SharedState& state_;
  PlainStream stream_;
  beast::flat_buffer buffer_;
  Slot slot_;
};

}  // namespace

void StartHttpSession(tcp::socket socket, Slot slot, SharedState& state) {
  if (state.tls != nullptr) {
    std::make_shared<TlsDetector>(std::move(socket), std::move(slot), state)->Start();
    return;
  }
  std::make_shared<HttpSession<PlainStream>>(PlainStream(std::move(socket)), beast::flat_buffer(),
                                             std::move(slot), state, /*refuse_plain=*/false)
      ->Start();
}

}  // namespace mapfuse::server
