#include "log.h"

#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <random>

namespace mapfuse::server {
namespace {

const char* LevelName(LogLevel level) {
  switch (level) {
    case LogLevel::kError:
      return "ERROR";
    case LogLevel::kWarn:
      return "WARN";
    case LogLevel::kInfo:
      return "INFO";
    case LogLevel::kDebug:
      return "DEBUG";
  }
  return "?";
}

const char* JsonLevelName(LogLevel level) {
  switch (level) {
    case LogLevel::kError:
      return "error";
    case LogLevel::kWarn:
      return "warn";
    case LogLevel::kInfo:
      return "info";
    case LogLevel::kDebug:
      return "debug";
  }
  return "?";
}

// "2026-12-17T08:15:15.123Z"
void AppendTime(std::string& out) {
  const auto now = std::chrono::system_clock::now();
  const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count();
  const std::time_t seconds = static_cast<std::time_t>(ms / 1000);
  std::tm utc{};
  gmtime_r(&seconds, &utc);
  char text[32];
  const int n = std::snprintf(text, sizeof text, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", utc.tm_year + 1900,
                              utc.tm_mon + 1, utc.tm_mday, utc.tm_hour, utc.tm_min, utc.tm_sec,
                              static_cast<int>(ms % 1000));
  if (n > 0) out.append(text, static_cast<size_t>(n));
}

// Length of the valid UTF-8 sequence at text[i], or 0 (RFC 3629: no overlongs, no surrogates).
size_t Utf8Length(std::string_view text, size_t i) {
  const auto byte = [&](size_t k) { return static_cast<unsigned char>(text[k]); };
  const unsigned char c = byte(i);
  size_t n = 0;
  unsigned char lo = 0x80, hi = 0xBF;
  if (c >= 0xC2 && c <= 0xDF) {
    n = 2;
  } else if (c >= 0xE0 && c <= 0xEF) {
    n = 3;
    if (c == 0xE0) lo = 0xA0;
    if (c == 0xED) hi = 0x9F;
  } else if (c >= 0xF0 && c <= 0xF4) {
    n = 4;
    if (c == 0xF0) lo = 0x90;
    if (c == 0xF4) hi = 0x8F;
  } else {
    return 0;
  }
  if (i + n > text.size()) return 0;
  if (byte(i + 1) < lo || byte(i + 1) > hi) return 0;
  for (size_t k = 2; k < n; ++k) {
    if (byte(i + k) < 0x80 || byte(i + k) > 0xBF) return 0;
  }
  return n;
}

// A JSON string of `text`; bytes that are not UTF-8 (a client's target may hold any) become U+FFFD,
// so every line parses.

void AppendJsonField(std::string& out, std::string_view name, std::string_view value) {
  out += ",\"";
  out += name;
  out += "\":";
  AppendJsonString(out, value);
}

// {"time":"…","level":"…"
void BeginJson(std::string& out, LogLevel level) {
  out = "{\"time\":\"";
  AppendTime(out);
  out += "\",\"level\":\"";
  out += JsonLevelName(level);
  out += '"';
}

bool IsRequestIdChar(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
         c == ':' || c == '-';
}

}  // namespace

void AppendJsonString(std::string& out, std::string_view text) {
  out.push_back('"');
  for (size_t i = 0; i < text.size();) {
    const unsigned char c = static_cast<unsigned char>(text[i]);
    if (c >= 0x80) {
      const size_t n = Utf8Length(text, i);
      if (n == 0) {
        out += "\\ufffd";
        ++i;
      } else {
        out.append(text.substr(i, n));
        i += n;
      }
      continue;
    }
    switch (c) {
      case '"':
        out += "\\\"";
        break;
      case '\\':
        out += "\\\\";
        break;
      case '\n':
        out += "\\n";
        break;
      case '\r':
        out += "\\r";
        break;
      case '\t':
        out += "\\t";
        break;
      default:
        if (c < 0x20 || c == 0x7f) {
          char escaped[8];
          std::snprintf(escaped, sizeof escaped, "\\u%04x", static_cast<unsigned>(c));
          out += escaped;
        } else {
          out.push_back(static_cast<char>(c));
        }
    }
    ++i;
  }
  out.push_back('"');
}

Logger::Logger(LogLevel level, LogFormat format) : level_(level), format_(format) {
  std::random_device device;
  char prefix[16];
  std::snprintf(prefix, sizeof prefix, "%08x", static_cast<unsigned>(device()));
  id_prefix_ = prefix;
}

void Logger::BeginLine(std::string& line, LogLevel level) {
  line.clear();
  AppendTime(line);
  line += ' ';
  line += LevelName(level);
  line += ' ';
}

void Logger::Write(std::string& line) {
  line.push_back('\n');
  std::lock_guard lock(mutex_);
  const char* data = line.data();
  size_t left = line.size();
  while (left > 0) {
    const ssize_t n = ::write(STDERR_FILENO, data, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;  // stderr is gone; nothing better to do with a log line
    data += n;
    left -= static_cast<size_t>(n);
  }
}

void Logger::Log(LogLevel level, std::string_view message, std::string_view request_id) {
  if (!Enabled(level)) return;
  std::string line;
  if (format_ == LogFormat::kJson) {
    BeginJson(line, level);
    AppendJsonField(line, "msg", message);
    if (!request_id.empty()) AppendJsonField(line, "request_id", request_id);
    line += '}';
  } else {
    BeginLine(line, level);
    line.append(message);
    if (!request_id.empty()) {
      line += " rid=";
      line += request_id;
    }
  }
  Write(line);
}

void Logger::LogRequest(const RequestLine& r, std::string& line) {
  if (!Enabled(LogLevel::kInfo)) return;
  const std::string_view method = r.method.empty() ? std::string_view("-") : r.method;
  const std::string_view target = r.target.empty() ? std::string_view("-") : r.target;
  if (format_ == LogFormat::kJson) {
    BeginJson(line, LogLevel::kInfo);
    AppendJsonField(line, "msg", "request");
    AppendJsonField(line, "request_id", r.request_id);
    AppendJsonField(line, "remote", r.remote);
    AppendJsonField(line, "method", method);
    AppendJsonField(line, "target", target);
    AppendJsonField(line, "route", r.route);
    char numbers[160];
    const int n =
        std::snprintf(numbers, sizeof numbers,
                      ",\"status\":%d,\"latency_ms\":%.3f,\"request_bytes\":%llu,\"response_bytes\":%llu",
                      r.status, r.latency_ms, static_cast<unsigned long long>(r.request_bytes),
                      static_cast<unsigned long long>(r.response_bytes));
    if (n > 0) line.append(numbers, static_cast<size_t>(n));
    if (!r.note.empty()) AppendJsonField(line, "note", r.note);
    line += '}';
  } else {
    BeginLine(line, LogLevel::kInfo);
    line += r.remote;
    line += ' ';
    line += method;
    line += ' ';
    line += target;
    char numbers[96];
    const int n = std::snprintf(numbers, sizeof numbers, " %d %.3fms %lluB", r.status, r.latency_ms,
                                static_cast<unsigned long long>(r.response_bytes));
    if (n > 0) line.append(numbers, static_cast<size_t>(n));
    if (!r.note.empty()) {
      line += ' ';
      line += r.note;
    }
    line += " rid=";
    line += r.request_id;
  }
  Write(line);
}

std::string Logger::RequestId(std::string_view incoming) {
  bool valid = !incoming.empty() && incoming.size() <= 128;
  for (size_t i = 0; valid && i < incoming.size(); ++i) valid = IsRequestIdChar(incoming[i]);
  if (valid) return std::string(incoming);
  char id[48];
  const int n =
      std::snprintf(id, sizeof id, "%s-%08llx", id_prefix_.c_str(),
                    static_cast<unsigned long long>(next_id_.fetch_add(1, std::memory_order_relaxed)));
  return std::string(id, n > 0 ? static_cast<size_t>(n) : 0);
}

}  // namespace mapfuse::server
