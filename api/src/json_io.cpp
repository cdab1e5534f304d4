#include "json_io.h"

#include <charconv>
#include <cmath>
#include <ctime>

#include "mapfuse/core/error.h"

namespace mapfuse::api {

using core::ThrowInvalid;

json ParseJsonObject(const Request& request) {
  const std::string type = request.ContentType();
  if (!type.empty() && type != "application/json") {
    throw core::Error(core::ErrorCode::kUnsupportedMediaType, "unsupported_media_type",
                      "expected Content-Type application/json, got " + type);
  }
  // Request bodies are shallow; a deeply nested one would recurse later (copies, dump, destruction
  // of nlohmann values are recursive: a million levels overflow the stack). The parser itself is
  // iterative, and discarded values are never built.
  constexpr int kMaxDepth = 64;
  bool too_deep = false;
  json body = json::parse(
      request.body,
      [&](int depth, json::parse_event_t, json&) {
        too_deep = too_deep || depth > kMaxDepth;
        return !too_deep;
      },
      /*allow_exceptions=*/false);
  if (too_deep) ThrowInvalid("invalid_json", "request body is nested deeper than 64 levels");
  if (body.is_discarded()) ThrowInvalid("invalid_json", "request body is not valid JSON");
  if (!body.is_object()) ThrowInvalid("invalid_json", "request body must be a JSON object");
  return body;
}

std::string QueryParam(const Request& r, const std::string& key, const std::string& fallback) {
  auto it = r.query.find(key);
  return it == r.query.end() ? fallback : it->second;
}

std::vector<std::string> SplitPath(const std::string& path) {
  std::vector<std::string> out;
  size_t start = 1;
  while (start <= path.size()) {
    size_t slash = path.find('/', start);
    if (slash == std::string::npos) slash = path.size();
    out.push_back(path.substr(start, slash - start));
    start = slash + 1;
  }
  return out;
}

void RejectUnknownKeys(const json& object, std::initializer_list<const char*> allowed, const std::string& where) {
  for (const auto& item : object.items()) {
    bool known = false;
    for (const char* key : allowed) known = known || item.key() == key;
    if (!known) ThrowInvalid("unknown_field", "unknown field '" + item.key() + "' in " + where);
  }
}

double FiniteNumber(const json& value, const std::string& where) {
  if (!value.is_number()) ThrowInvalid("invalid_field", where + " must be a number");
  const double v = value.get<double>();
  if (!std::isfinite(v)) ThrowInvalid("invalid_field", where + " must be finite");
  return v;
}

Eigen::Vector3d Vec3(const json& value, const std::string& where) {
  if (!value.is_array() || value.size() != 3) ThrowInvalid("invalid_field", where + " must be [x, y, z]");
  return {FiniteNumber(value[0], where), FiniteNumber(value[1], where), FiniteNumber(value[2], where)};
}

const json* Member(const json& object, const char* key) {
  auto it = object.find(key);
  return it == object.end() ? nullptr : &*it;
}

uint64_t ParseUnsigned(const std::string& text, const std::string& where) {
  uint64_t v = 0;
  auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || end != text.data() + text.size() || text.empty()) {
    ThrowInvalid("invalid_parameter", where + " must be a non-negative integer");
  }
  return v;
}

double ParseFiniteDouble(const std::string& text, const std::string& where) {
  double v = 0;
  auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), v);
  if (ec != std::errc() || end != text.data() + text.size() || text.empty() || !std::isfinite(v)) {
    ThrowInvalid("invalid_parameter", where + " must be a finite number");
  }
  return v;
}

std::vector<double> ParseNumberList(const std::string& text, size_t n, const std::string& where) {
  std::vector<double> out;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t comma = text.find(',', start);
    const std::string part = text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    out.push_back(ParseFiniteDouble(part, where));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  if (out.size() != n) ThrowInvalid("invalid_parameter", where + " must have " + std::to_string(n) + " numbers");
  return out;
}

std::optional<uint64_t> RequestedVersion(const Request& request, const json* body) {
  if (body != nullptr) {
    if (const json* v = Member(*body, "version")) {
      if (!v->is_number_unsigned()) ThrowInvalid("invalid_field", "version must be a non-negative integer");
      return v->get<uint64_t>();
    }
  }
  auto it = request.query.find("version");
  if (it == request.query.end()) return std::nullopt;
  return ParseUnsigned(it->second, "version");
}

core::SensorModel SensorModelFromJson(const json& value) {
  if (!value.is_object()) ThrowInvalid("invalid_field", "sensor_model must be an object");
  RejectUnknownKeys(value, {"prob_hit", "prob_miss", "clamp_min", "clamp_max", "occupancy_threshold"}, "sensor_model");
  core::SensorModel m;
  auto read = [&](const char* key, double& out) {
    if (const json* v = Member(value, key)) out = FiniteNumber(*v, std::string("sensor_model.") + key);
  };
  read("prob_hit", m.prob_hit);
  read("prob_miss", m.prob_miss);
  read("clamp_min", m.clamp_min);
  read("clamp_max", m.clamp_max);
  read("occupancy_threshold", m.occupancy_threshold);
  core::Validate(m);
  return m;
}

json ToJson(const core::SensorModel& m) {
  return {{"prob_hit", m.prob_hit},
          {"prob_miss", m.prob_miss},
          {"clamp_min", m.clamp_min},
          {"clamp_max", m.clamp_max},
          {"occupancy_threshold", m.occupancy_threshold}};
}

std::string IsoTime(int64_t ms) {
  const std::time_t seconds = static_cast<std::time_t>(ms / 1000);
  std::tm tm{};
  gmtime_r(&seconds, &tm);
  char buffer[40];
  std::strftime(buffer, sizeof buffer, "%Y-%m-%dT%H:%M:%S", &tm);
  char out[48];
  std::snprintf(out, sizeof out, "%s.%03dZ", buffer, static_cast<int>(ms % 1000));
  return out;
}

json ToJson(const storage::MapRecord& r) {
  return {{"id", r.id},
          {"name", r.name},
          {"resolution_m", r.resolution_m},
          {"sensor_model", ToJson(r.sensor_model)},
          {"version", r.version},
          {"created", IsoTime(r.created_ms)},
          {"updated", IsoTime(r.updated_ms)}};
}

Response JsonResponse(int status, const json& body) {
  Response r;
  r.status = status;
  r.content_type = "application/json";
  r.body = body.dump(-1, ' ', false, json::error_handler_t::replace);
  return r;
}

}  // namespace mapfuse::api
