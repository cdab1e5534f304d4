#include "mapfuse/tools/replay.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <nlohmann/json.hpp>
#include <ostream>
#include <set>
#include <thread>

#include "mapfuse/tools/text.h"

namespace mapfuse::tools {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;

Clock::duration Seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

double SecondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

std::string Format(const char* format, double value) {
  char buffer[64];
  std::snprintf(buffer, sizeof buffer, format, value);
  return buffer;
}

class Replay {
 public:
  Replay(StreamTransport& transport, FrameSource source, const ReplayOptions& options, std::ostream& log)
      : transport_(transport), source_(std::move(source)), options_(options), log_(log) {}

  ReplayResult Run(const std::string& hello_json) {
    start_ = Clock::now();
    try {
      window_ = WindowFor(hello_json);
      transport_.SendText(hello_json);
      if (Welcome()) Stream();
    } catch (const std::runtime_error& e) {  // the transport: connection lost or closed
      if (!bye_received_) {
        result_.failed = true;
        result_.failure = e.what();
      }
    }
    result_.unanswered = inflight_.size() + resend_.size();
    result_.elapsed_s = SecondsSince(start_);
    if (result_.final_version < 0) result_.final_version = last_version_;
    EndProgress();
    transport_.Close();
    return result_;
  }

 private:
  struct Slot {
    OutgoingFrame frame;
  };

  int WindowFor(const std::string& hello_json) const {
    int queue = 64;
    const json hello = json::parse(hello_json, nullptr, false);
    if (hello.is_object() && hello.contains("queue") && hello["queue"].contains("max_frames") &&
        hello["queue"]["max_frames"].is_number_integer()) {
      queue = hello["queue"]["max_frames"].get<int>();
    }
    return std::max(1, std::min(options_.window_frames, queue));
  }

  // Waits for welcome; false (with the reason in the result) when the server refuses the hello.
  bool Welcome() {
    const Clock::time_point deadline = Clock::now() + Seconds(options_.welcome_timeout_s);
    while (Clock::now() < deadline) {
      const std::optional<std::string> text = transport_.Receive(Remaining(deadline));
      if (!text) continue;
      try {
        const json message = json::parse(*text, nullptr, false);
        const std::string op = message.is_object() ? message.value("op", "") : "";
        if (op == "welcome") {
          result_.session = message.value("session", "");
          next_seq_ = message.value("next_seq", uint64_t{1});
          last_version_ = message.value("version", int64_t{-1});
          return true;
        }
        if (op == "error") {
          result_.failed = true;
          result_.failure = "hello refused: " + message.value("code", std::string("?")) + ": " +
                            message.value("message", std::string());
          return false;
        }
      } catch (const json::exception&) {
        // falls through: reported below like any other unexpected message
      }
      log_ << "ignored before welcome: " << text->substr(0, 200) << "\n";
    }
    result_.failed = true;
    result_.failure = "no welcome within " + Format("%.0f", options_.welcome_timeout_s) + " s";
    return false;
  }

  static std::chrono::milliseconds Remaining(Clock::time_point deadline) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now());
    return std::clamp(left, std::chrono::milliseconds(1), std::chrono::milliseconds(200));
  }

  void Stream() {
    next_ = Pull();
    last_answer_ = Clock::now();
    stats_due_ = Clock::now() + Seconds(options_.stats_period_s);
    progress_due_ = Clock::now();
    bool stalled = false;
    while (true) {
      SendWhatWeMay();
      if (!next_ && resend_.empty() && inflight_.empty()) break;
      Clock::time_point wake = std::min(stats_due_, progress_due_);
      if (!resend_.empty()) wake = std::min(wake, resume_at_);
      if (next_ && options_.realtime && first_sent_) wake = std::min(wake, Due(*next_));
      const std::optional<std::string> text = transport_.Receive(Remaining(wake));
      if (text) Handle(*text);
      Periodic();
      if (!inflight_.empty() && SecondsSince(last_answer_) > options_.ack_timeout_s) {
        stalled = true;
        break;
      }
    }
    if (stalled) {
      log_ << (progress_open_ ? "\n" : "") << "no answer from the server for "
           << Format("%.0f", options_.ack_timeout_s) << " s with " << inflight_.size()
           << " frames outstanding; ending the session\n";
      progress_open_ = false;
    }
    Bye();
  }

  std::optional<OutgoingFrame> Pull() {
    if (source_failed_) return std::nullopt;
    try {
      return source_();
    } catch (const InputError& e) {
      source_failed_ = true;
      result_.failed = true;  // the replay is incomplete: fail it, but end the session cleanly
      result_.failure = e.what();
      log_ << (progress_open_ ? "\n" : "") << "input error, stopping: " << e.what() << "\n";
      progress_open_ = false;
      return std::nullopt;
    }
  }

  Clock::time_point Due(const OutgoingFrame& frame) const {
    return first_sent_time_ +
           std::chrono::nanoseconds(std::max<int64_t>(0, frame.stamp_ns - first_stamp_ns_));
  }

  void SendWhatWeMay() {
    while (static_cast<int>(inflight_.size()) < window_) {
      const Clock::time_point now = Clock::now();
      if (!resend_.empty()) {
        if (now < resume_at_) return;  // new frames wait too, so that the server sees them in order
        const uint64_t seq = *resend_.begin();
        resend_.erase(resend_.begin());
        transport_.SendBinary(resend_frames_.at(seq).frame.bytes);
        inflight_.emplace(seq, std::move(resend_frames_.at(seq)));
        resend_frames_.erase(seq);
        ++result_.resent;
        continue;
      }
      if (!next_) return;
      if (options_.realtime && first_sent_ && Due(*next_) > now) return;
      if (!first_sent_) {
        first_sent_ = true;
        first_sent_time_ = now;
        first_stamp_ns_ = next_->stamp_ns;
      }
      const uint64_t seq = next_seq_++;
      SetSequence(next_->bytes, seq);
      transport_.SendBinary(next_->bytes);
      if (inflight_.empty()) last_answer_ = now;  // the ack clock starts with the first outstanding frame
      inflight_.emplace(seq, Slot{std::move(*next_)});
      ++result_.frames;
      next_ = Pull();
    }
  }

  void Handle(const std::string& text) {
    try {
      HandleJson(text);
    } catch (const json::exception& e) {  // a member of the wrong type
      Print("ignored a malformed message (" + std::string(e.what()) + "): " + text.substr(0, 200));
    }
  }

  void HandleJson(const std::string& text) {
    const json message = json::parse(text, nullptr, false);
    if (!message.is_object()) {
      log_ << "ignored a message that is not a JSON object: " << text.substr(0, 200) << "\n";
      return;
    }
    const std::string op = message.value("op", "");
    if (op == "ack") {
      const uint64_t seq = message.value("seq", uint64_t{0});
      last_version_ = std::max(last_version_, message.value("version", int64_t{-1}));
      if (inflight_.erase(seq) != 0) {
        ++result_.acked;
        last_answer_ = Clock::now();
        resume_at_ = Clock::now();  // the queue has room again
      }
    } else if (op == "error") {
      const std::string code = message.value("code", std::string("?"));
      const std::string why = message.value("message", std::string());
      if (!message.contains("seq") || !message["seq"].is_number_unsigned()) {
        Print("server error: " + code + ": " + why);
        return;
      }
      const uint64_t seq = message["seq"].get<uint64_t>();
      const auto it = inflight_.find(seq);
      if (it == inflight_.end()) return;
      last_answer_ = Clock::now();
      if (code == "queue_full") {
        resend_.insert(seq);
        resend_frames_.emplace(seq, std::move(it->second));
        inflight_.erase(it);
        resume_at_ = Clock::now() + Seconds(options_.queue_full_retry_s);
        return;
      }
      inflight_.erase(it);
      ++result_.errors;
      if (result_.errors <= options_.max_error_lines) {
        Print("frame " + std::to_string(seq) + ": " + code + ": " + why);
      } else if (result_.errors == options_.max_error_lines + 1) {
        Print("further frame errors are only counted");
      }
    } else if (op == "stats") {
      server_queued_ = message.value("queued", int64_t{-1});
      last_version_ = std::max(last_version_, message.value("version", int64_t{-1}));
    } else if (op == "bye") {
      bye_received_ = true;
      result_.final_version = message.value("version", last_version_);
    }
  }

  void Periodic() {
    const Clock::time_point now = Clock::now();
    if (now >= stats_due_) {
      transport_.SendText(R"({"op":"stats"})");
      stats_due_ = now + Seconds(options_.stats_period_s);
    }
    if (options_.progress && now >= progress_due_) {
      PrintProgress();
      progress_due_ = now + Seconds(options_.progress_period_s);
    }
  }

  void PrintProgress() {
    const double elapsed = std::max(1e-3, SecondsSince(start_));
    std::string line = "sent " + std::to_string(result_.frames) + ", acked " + std::to_string(result_.acked) +
                       ", errors " + std::to_string(result_.errors) + ", " +
                       Format("%.1f", static_cast<double>(result_.acked) / elapsed) +
                       " frames/s, in flight " + std::to_string(inflight_.size()) + ", server queue " +
                       (server_queued_ < 0 ? std::string("?") : std::to_string(server_queued_)) +
                       ", version " + std::to_string(last_version_);
    if (options_.progress_carriage_return) {
      log_ << "\r" << line << "\x1b[K" << std::flush;
      progress_open_ = true;
    } else {
      log_ << line << "\n";
    }
  }

  void EndProgress() {
    if (!options_.progress) return;
    PrintProgress();
    if (progress_open_) log_ << "\n";
    progress_open_ = false;
  }

  // Per-frame and session messages, on their own line even while a progress line is open.
  void Print(const std::string& line) {
    log_ << (progress_open_ ? "\r\x1b[K" : "") << line << "\n";
    if (progress_open_) PrintProgress();
  }

  void Bye() {
    transport_.SendText(R"({"op":"bye"})");
    const Clock::time_point deadline = Clock::now() + Seconds(options_.bye_timeout_s);
    while (!bye_received_ && Clock::now() < deadline) {
      const std::optional<std::string> text = transport_.Receive(Remaining(deadline));
      if (text) Handle(*text);
    }
    if (!bye_received_) {
      result_.failed = true;
      result_.failure = "no answer to bye within " + Format("%.0f", options_.bye_timeout_s) + " s";
    }
  }

  StreamTransport& transport_;
  FrameSource source_;
  const ReplayOptions& options_;
  std::ostream& log_;
  ReplayResult result_;

  int window_ = 1;
  uint64_t next_seq_ = 1;
  std::optional<OutgoingFrame> next_;
  bool source_failed_ = false;
  std::map<uint64_t, Slot> inflight_;
  std::set<uint64_t> resend_;
  std::map<uint64_t, Slot> resend_frames_;
  Clock::time_point start_, last_answer_, stats_due_, progress_due_, resume_at_;
  bool first_sent_ = false;
  Clock::time_point first_sent_time_;
  int64_t first_stamp_ns_ = 0;
  int64_t last_version_ = -1;
  int64_t server_queued_ = -1;
  bool bye_received_ = false;
  bool progress_open_ = false;
};

}  // namespace

ReplayResult RunReplay(StreamTransport& transport, const std::string& hello_json, FrameSource source,
                       const ReplayOptions& options, std::ostream& log) {
  Replay replay(transport, std::move(source), options, log);
  return replay.Run(hello_json);
}

std::string SummaryLine(const ReplayResult& r) {
  const double fps = r.elapsed_s > 0 ? static_cast<double>(r.acked) / r.elapsed_s : 0;
  std::string line = "frames " + std::to_string(r.frames) + ", acked " + std::to_string(r.acked) +
                     ", errors " + std::to_string(r.errors) + ", resent " + std::to_string(r.resent) +
                     ", unanswered " + std::to_string(r.unanswered) + ", final version " +
                     (r.final_version < 0 ? std::string("?") : std::to_string(r.final_version)) +
                     ", elapsed " + Format("%.2f", r.elapsed_s) + " s, " + Format("%.1f", fps) + " frames/s";
  if (!r.session.empty()) line += ", session " + r.session;
  return line;
}

}  // namespace mapfuse::tools
