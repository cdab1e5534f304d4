// Private: strict JSON request parsing (unknown keys rejected, numbers finite, types checked) with
// stable error reasons, and the JSON forms of the API's objects.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <initializer_list>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "mapfuse/api/http.h"
#include "mapfuse/core/sensor_model.h"
#include "mapfuse/storage/store.h"

namespace mapfuse::api {

using nlohmann::json;

/// Parses a JSON object body. 415 unless the content type is application/json (or absent), 400
/// "invalid_json" on a syntax error or a non-object.
json ParseJsonObject(const Request& request);

/// 400 "unknown_field" naming the first key of `object` not in `allowed`.
void RejectUnknownKeys(const json& object, std::initializer_list<const char*> allowed, const std::string& where);

/// Required finite number; 400 "invalid_field" naming `where` otherwise.
double FiniteNumber(const json& value, const std::string& where);
/// [x, y, z] of finite numbers.
Eigen::Vector3d Vec3(const json& value, const std::string& where);
/// Optional member: nullopt when absent.
const json* Member(const json& object, const char* key);

/// Unsigned integer from a query parameter or JSON member; 400 "invalid_parameter".
uint64_t ParseUnsigned(const std::string& text, const std::string& where);
double ParseFiniteDouble(const std::string& text, const std::string& where);
/// "x,y,z" (or n comma-separated numbers).
std::vector<double> ParseNumberList(const std::string& text, size_t n, const std::string& where);

/// The version requested by `?version=` or a JSON "version" member (the JSON one wins).
std::optional<uint64_t> RequestedVersion(const Request& request, const json* body = nullptr);

core::SensorModel SensorModelFromJson(const json& value);
json ToJson(const core::SensorModel& model);
json ToJson(const storage::MapRecord& record);
std::string IsoTime(int64_t ms);

/// A query parameter's value, or `fallback` when absent.
std::string QueryParam(const Request& r, const std::string& key, const std::string& fallback = {});
/// "/v1/maps/3/x" -> {"v1", "maps", "3", "x"}.
std::vector<std::string> SplitPath(const std::string& path);

/// Response helpers.
Response JsonResponse(int status, const json& body);

}  // namespace mapfuse::api
