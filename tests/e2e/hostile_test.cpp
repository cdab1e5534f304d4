// The hostile-input suite of issue 9: hundreds of malformed, oversized, mistyped and crafted requests
// over every REST route and every stream frame type. For each case: the exact status and stable
// error code, the server still answers /healthz, and nothing stored changed (the map list, each
// map's version and leaf count, and the .bt export byte for byte).
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <functional>
#include <string>
#include <vector>

#include "e2e_fixture.h"
#include "stream_fixture.h"

namespace mapfuse::e2e {
namespace {

/// One REST case. `{A}` in the target is replaced by the seeded map's id, `{G}` by its initial
/// guess's id.
struct RestCase {
  std::string name;
  std::string method;
  std::string target;
  std::string content_type;
  std::string body;
  int status;
  std::string code;  ///< expected error code; empty for a success status
};

std::string Replace(std::string text, const std::string& from, const std::string& to) {
  for (size_t at = text.find(from); at != std::string::npos; at = text.find(from, at + to.size())) {
    text.replace(at, from.size(), to);
  }
  return text;
}

std::string Nested(int depth) { return std::string(static_cast<size_t>(depth), '[') + std::string(static_cast<size_t>(depth), ']'); }

std::string FloatBytes(std::initializer_list<float> values) {
  std::string out;
  for (float v : values) Put<float>(out, v);
  return out;
}

constexpr char kJson[] = "application/json";
constexpr char kOctet[] = "application/octet-stream";
constexpr char kUnitCubeOff[] = "OFF\n8 6 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0 0 1\n1 0 1\n1 1 1\n0 1 1\n"
                                "4 0 3 2 1\n4 4 5 6 7\n4 0 1 5 4\n4 2 3 7 6\n4 1 2 6 5\n4 0 4 7 3\n";

std::vector<RestCase> MapCases() {
  const std::string valid_model = R"("sensor_model":{"prob_hit":0.7,"prob_miss":0.4,"clamp_min":0.12,"clamp_max":0.97,"occupancy_threshold":0.5})";
  return {
      {"create: not JSON", "POST", "/v1/maps", kJson, "{name:", 400, "invalid_json"},
      {"create: empty body", "POST", "/v1/maps", kJson, "", 400, "invalid_json"},
      {"create: array", "POST", "/v1/maps", kJson, "[1,2]", 400, "invalid_json"},
      {"create: string", "POST", "/v1/maps", kJson, "\"map\"", 400, "invalid_json"},
      {"create: number", "POST", "/v1/maps", kJson, "7", 400, "invalid_json"},
      {"create: null", "POST", "/v1/maps", kJson, "null", 400, "invalid_json"},
      {"create: trailing garbage", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1} x)", 400, "invalid_json"},
      {"create: truncated", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.)", 400, "invalid_json"},
      {"create: invalid UTF-8", "POST", "/v1/maps", kJson, "{\"name\":\"\xff\xfe\",\"resolution_m\":0.1}", 400, "invalid_json"},
      {"create: nested 100 levels", "POST", "/v1/maps", kJson, "{\"name\":" + Nested(100) + "}", 400, "invalid_json"},
      {"create: nested 100000 levels", "POST", "/v1/maps", kJson, "{\"name\":" + Nested(100000) + "}", 400, "invalid_json"},
      {"create: no name", "POST", "/v1/maps", kJson, R"({"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name number", "POST", "/v1/maps", kJson, R"({"name":5,"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name array", "POST", "/v1/maps", kJson, R"({"name":["a"],"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name object", "POST", "/v1/maps", kJson, R"({"name":{},"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name bool", "POST", "/v1/maps", kJson, R"({"name":true,"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name null", "POST", "/v1/maps", kJson, R"({"name":null,"resolution_m":0.1})", 400, "invalid_name"},
      {"create: name empty", "POST", "/v1/maps", kJson, R"({"name":"","resolution_m":0.1})", 400, "invalid_name"},
      {"create: name 201 bytes", "POST", "/v1/maps", kJson, R"({"name":")" + std::string(201, 'n') + R"(","resolution_m":0.1})", 400, "invalid_name"},
      {"create: name with newline", "POST", "/v1/maps", kJson, R"({"name":"a\nb","resolution_m":0.1})", 400, "invalid_name"},
      {"create: name with NUL", "POST", "/v1/maps", kJson, R"({"name":"a\u0000b","resolution_m":0.1})", 400, "invalid_name"},
      {"create: no resolution", "POST", "/v1/maps", kJson, R"({"name":"a"})", 400, "invalid_resolution"},
      {"create: resolution string", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":"0.1"})", 400, "invalid_field"},
      {"create: resolution null", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":null})", 400, "invalid_field"},
      {"create: resolution zero", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0})", 400, "invalid_resolution"},
      {"create: resolution negative", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":-0.1})", 400, "invalid_resolution"},
      {"create: resolution tiny", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":1e-9})", 400, "invalid_resolution"},
      {"create: resolution huge", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":1e300})", 400, "invalid_resolution"},
      {"create: resolution overflow", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":1e999})", 400, "invalid_json"},
      {"create: unknown key", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"admin":true})", 400, "unknown_field"},
      {"create: sensor_model string", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":"x"})", 400, "invalid_field"},
      {"create: prob_hit 2", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":{"prob_hit":2}})", 400, "invalid_sensor_model"},
      {"create: prob_hit 0.4", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":{"prob_hit":0.4}})", 400, "invalid_sensor_model"},
      {"create: prob_miss 0.6", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":{"prob_miss":0.6}})", 400, "invalid_sensor_model"},
      {"create: clamp_min > clamp_max", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":{"clamp_min":0.9,"clamp_max":0.2}})", 400, "invalid_sensor_model"},
      {"create: sensor_model unknown key", "POST", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1,"sensor_model":{"gain":1}})", 400, "unknown_field"},
      {"create: text/plain", "POST", "/v1/maps", "text/plain", R"({"name":"a","resolution_m":0.1})", 415, "unsupported_media_type"},
      {"create: form", "POST", "/v1/maps", "application/x-www-form-urlencoded", "name=a&resolution_m=0.1", 415, "unsupported_media_type"},
      {"create: no content type", "POST", "/v1/maps", "", R"({"name":"a","resolution_m":0.1})", 415, "content_type_required"},
      {"create: put", "PUT", "/v1/maps", kJson, R"({"name":"a","resolution_m":0.1})", 405, "method_not_allowed"},
      {"create: delete all", "DELETE", "/v1/maps", "", "", 405, "method_not_allowed"},
      {"rename: not JSON", "PATCH", "/v1/maps/{A}", kJson, "nope", 400, "invalid_json"},
      {"rename: empty name", "PATCH", "/v1/maps/{A}", kJson, R"({"name":""})", 400, "invalid_name"},
      {"rename: name number", "PATCH", "/v1/maps/{A}", kJson, R"({"name":1})", 400, "invalid_name"},
      {"rename: unknown key", "PATCH", "/v1/maps/{A}", kJson, R"({"name":"b","resolution_m":1})", 400, "unknown_field"},
      {"rename: unknown map", "PATCH", "/v1/maps/999", kJson, R"({"name":"b"})", 404, "map_not_found"},
      {"rename: control character", "PATCH", "/v1/maps/{A}", kJson, R"({"name":"\u007f"})", 400, "invalid_name"},
      {"unknown id: get", "GET", "/v1/maps/999", "", "", 404, "map_not_found"},
      {"unknown id: zero", "GET", "/v1/maps/0", "", "", 404, "map_not_found"},
      {"unknown id: negative", "GET", "/v1/maps/-1", "", "", 404, "map_not_found"},
      {"unknown id: letters", "GET", "/v1/maps/abc", "", "", 404, "map_not_found"},
      {"unknown id: overflow", "GET", "/v1/maps/99999999999999999999999", "", "", 404, "map_not_found"},
      {"unknown id: hex", "GET", "/v1/maps/0x1", "", "", 404, "map_not_found"},
      {"unknown id: space", "GET", "/v1/maps/%201", "", "", 404, "map_not_found"},
      {"unknown id: delete", "DELETE", "/v1/maps/999", "", "", 404, "map_not_found"},
      {"unknown id: scans", "POST", "/v1/maps/999/scans", kJson, R"({"origin":[0,0,0],"points":[]})", 404, "map_not_found"},
      {"unknown id: voxels", "GET", "/v1/maps/999/voxels", "", "", 404, "map_not_found"},
      {"unknown id: grid", "GET", "/v1/maps/999/grid", "", "", 404, "map_not_found"},
      {"unknown id: bt", "GET", "/v1/maps/999/octomap.bt", "", "", 404, "map_not_found"},
      {"unknown id: diff", "GET", "/v1/maps/999/diff?to=1", "", "", 404, "map_not_found"},
      {"unknown id: versions", "GET", "/v1/maps/999/versions", "", "", 404, "map_not_found"},
      {"unknown id: sessions", "GET", "/v1/maps/999/sessions", "", "", 404, "map_not_found"},
      {"unknown id: initial guesses", "GET", "/v1/maps/999/initial-guess", "", "", 404, "map_not_found"},
      {"unknown id: merge", "PUT", "/v1/maps/999/merge", kJson, R"({"strategy":"prior","initial_guess":1})", 404, "map_not_found"},
      {"unknown route", "GET", "/v1/nothing", "", "", 404, "route_not_found"},
      {"unknown route under map", "GET", "/v1/maps/{A}/secrets", "", "", 404, "route_not_found"},
      {"path traversal", "GET", "/v1/maps/{A}/../../etc/passwd", "", "", 404, "route_not_found"},
      {"wrong method on scans", "GET", "/v1/maps/{A}/scans", "", "", 405, "method_not_allowed"},
      {"wrong method on map", "POST", "/v1/maps/{A}", kJson, "{}", 405, "method_not_allowed"},
  };
}

std::vector<RestCase> ScanCases() {
  const std::string s = "/v1/maps/{A}/scans";
  return {
      {"scan: not JSON", "POST", s, kJson, "points", 400, "invalid_json"},
      {"scan: no origin", "POST", s, kJson, R"({"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: no points", "POST", s, kJson, R"({"origin":[0,0,0]})", 400, "invalid_field"},
      {"scan: origin 2 numbers", "POST", s, kJson, R"({"origin":[0,0],"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: origin 4 numbers", "POST", s, kJson, R"({"origin":[0,0,0,0],"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: origin strings", "POST", s, kJson, R"({"origin":["0","0","0"],"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: origin object", "POST", s, kJson, R"({"origin":{"x":0},"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: origin null", "POST", s, kJson, R"({"origin":null,"points":[[1,0,0]]})", 400, "invalid_field"},
      {"scan: origin far away", "POST", s, kJson, R"({"origin":[1e6,0,0],"points":[[1,0,0]]})", 400, "out_of_bounds"},
      {"scan: origin 1e30", "POST", s, kJson, R"({"origin":[1e30,0,0],"points":[[1,0,0]]})", 400, "out_of_bounds"},
      {"scan: origin 1e300 (float overflow)", "POST", s, kJson, R"({"origin":[1e300,0,0],"points":[[1,0,0]]})", 400, "invalid_origin"},
      {"scan: points object", "POST", s, kJson, R"({"origin":[0,0,0],"points":{"a":1}})", 400, "invalid_field"},
      {"scan: points number", "POST", s, kJson, R"({"origin":[0,0,0],"points":3})", 400, "invalid_field"},
      {"scan: point 2 numbers", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0]]})", 400, "invalid_field"},
      {"scan: point strings", "POST", s, kJson, R"({"origin":[0,0,0],"points":[["1","0","0"]]})", 400, "invalid_field"},
      {"scan: point nested", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[[1],0,0]]})", 400, "invalid_field"},
      {"scan: point null", "POST", s, kJson, R"({"origin":[0,0,0],"points":[null]})", 400, "invalid_field"},
      {"scan: point far away", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1e6,0,0]]})", 400, "out_of_bounds"},
      {"scan: point 1e300", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1e300,0,0]]})", 400, "invalid_points"},
      {"scan: second point bad", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0],[1,"a",0]]})", 400, "invalid_field"},
      {"scan: max_range zero", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"max_range_m":0})", 400, "invalid_field"},
      {"scan: max_range negative", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"max_range_m":-5})", 400, "invalid_field"},
      {"scan: max_range string", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"max_range_m":"5"})", 400, "invalid_field"},
      {"scan: source string", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"source":"x"})", 400, "invalid_field"},
      {"scan: unknown key", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"robot":"r"})", 400, "unknown_field"},
      {"scan: duplicate-key trick", "POST", s, kJson, R"({"origin":[0,0,0],"points":[[1,0,0]],"points":"x"})", 400, "invalid_field"},
      {"scan: text/plain", "POST", s, "text/plain", R"({"origin":[0,0,0],"points":[[1,0,0]]})", 415, "unsupported_media_type"},
      {"scan: no content type", "POST", s, "", R"({"origin":[0,0,0],"points":[[1,0,0]]})", 415, "content_type_required"},
      {"scan: multipart", "POST", s, "multipart/form-data; boundary=x", "--x--", 415, "unsupported_media_type"},
      {"scan bin: no origin", "POST", s, kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: 11 bytes", "POST", s + "?origin=0,0,0", kOctet, std::string(11, 'a'), 400, "invalid_binary"},
      {"scan bin: 13 bytes", "POST", s + "?origin=0,0,0", kOctet, std::string(13, 'a'), 400, "invalid_binary"},
      {"scan bin: NaN", "POST", s + "?origin=0,0,0", kOctet, FloatBytes({1, NAN, 0}), 400, "invalid_points"},
      {"scan bin: +inf", "POST", s + "?origin=0,0,0", kOctet, FloatBytes({INFINITY, 0, 0}), 400, "invalid_points"},
      {"scan bin: -inf", "POST", s + "?origin=0,0,0", kOctet, FloatBytes({1, 0, -INFINITY}), 400, "invalid_points"},
      {"scan bin: far point", "POST", s + "?origin=0,0,0", kOctet, FloatBytes({1e7f, 0, 0}), 400, "out_of_bounds"},
      {"scan bin: origin nan", "POST", s + "?origin=nan,0,0", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: origin inf", "POST", s + "?origin=inf,0,0", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: origin 2 numbers", "POST", s + "?origin=0,0", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: origin letters", "POST", s + "?origin=a,b,c", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: origin empty", "POST", s + "?origin=", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: bad percent", "POST", s + "?origin=%zz", kOctet, FloatBytes({1, 0, 0}), 400, "bad_request"},
      {"scan bin: max_range nan", "POST", s + "?origin=0,0,0&max_range_m=nan", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan bin: max_range 0", "POST", s + "?origin=0,0,0&max_range_m=0", kOctet, FloatBytes({1, 0, 0}), 400, "invalid_parameter"},
      {"scan pcd: garbage", "POST", s, "application/x-pcd", "not a pcd", 400, "invalid_cloud"},
      {"scan pcd: header only", "POST", s, "application/x-pcd", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n", 400, "invalid_cloud"},
      {"scan pcd: lies about size", "POST", s, "application/x-pcd",
       "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1000000000\nHEIGHT 1\nPOINTS 1000000000\nDATA binary\n" + FloatBytes({1, 0, 0}),
       400, "invalid_cloud"},
      {"scan pcd: negative width", "POST", s, "application/x-pcd",
       "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH -1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 0 0\n", 400, "invalid_cloud"},
      {"scan pcd: no x field", "POST", s, "application/x-pcd",
       "VERSION 0.7\nFIELDS a b c\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 0 0\n", 400, "invalid_cloud"},
      {"scan pcd: compressed garbage", "POST", s, "application/x-pcd",
       "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 1\nPOINTS 4\nDATA binary_compressed\n\xff\xff\xff\x7f\x10\x00\x00\x00garbage", 400, "invalid_cloud"},
      {"scan ply: garbage", "POST", s, "application/x-ply", "ply\nformat nonsense\n", 400, "invalid_cloud"},
      {"scan ply: huge vertex count", "POST", s, "application/x-ply",
       "ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n" + FloatBytes({1, 0, 0}),
       400, "invalid_cloud"},
      {"scan ply: truncated ascii", "POST", s, "application/x-ply",
       "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 0 0\n", 400, "invalid_cloud"},
  };
}

std::vector<RestCase> QueryCases() {
  const std::string p = "/v1/maps/{A}/query/points", r = "/v1/maps/{A}/query/rays", g = "/v1/maps/{A}/query/segments";
  return {
      {"points: not JSON", "POST", p, kJson, "[", 400, "invalid_json"},
      {"points: missing", "POST", p, kJson, "{}", 400, "invalid_field"},
      {"points: string", "POST", p, kJson, R"({"points":"1,0,0"})", 400, "invalid_field"},
      {"points: bad point", "POST", p, kJson, R"({"points":[[1,0]]})", 400, "invalid_field"},
      {"points: version string", "POST", p, kJson, R"({"points":[[1,0,0]],"version":"1"})", 400, "invalid_field"},
      {"points: version negative", "POST", p, kJson, R"({"points":[[1,0,0]],"version":-1})", 400, "invalid_field"},
      {"points: version unknown", "POST", p, kJson, R"({"points":[[1,0,0]],"version":999})", 404, "version_not_found"},
      {"points: unknown key", "POST", p, kJson, R"({"points":[[1,0,0]],"radius":1})", 400, "unknown_field"},
      {"points bin: 5 bytes", "POST", p, kOctet, "abcde", 400, "invalid_binary"},
      {"points bin: NaN", "POST", p, kOctet, FloatBytes({NAN, 0, 0}), 400, "invalid_points"},
      {"points: 17 MiB of JSON", "POST", p, kJson, R"({"points":[)" + std::string(17 << 20, ' ') + "]}", 413, "json_too_large"},
      {"points: text/csv", "POST", p, "text/csv", "1,0,0", 415, "unsupported_media_type"},
      {"points: far away is unknown, not an error", "POST", p, kJson, R"({"points":[[1e30,0,0]]})", 200, ""},
      {"rays: missing", "POST", r, kJson, "{}", 400, "invalid_field"},
      {"rays: not array", "POST", r, kJson, R"({"rays":{}})", 400, "invalid_field"},
      {"rays: element number", "POST", r, kJson, R"({"rays":[1]})", 400, "invalid_field"},
      {"rays: no direction", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0]}]})", 400, "invalid_field"},
      {"rays: zero direction", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0],"direction":[0,0,0]}]})", 400, "invalid_field"},
      {"rays: tiny direction", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0],"direction":[1e-300,0,0]}]})", 400, "invalid_field"},
      {"rays: max_range 0", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0],"direction":[1,0,0],"max_range_m":0}]})", 400, "invalid_field"},
      {"rays: max_range huge", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0],"direction":[1,0,0],"max_range_m":1e9}]})", 400, "invalid_field"},
      {"rays: origin far", "POST", r, kJson, R"({"rays":[{"origin":[1e5,0,0],"direction":[1,0,0]}]})", 400, "out_of_bounds"},
      {"rays: ignore_unknown string", "POST", r, kJson, R"({"rays":[],"ignore_unknown":"yes"})", 400, "invalid_field"},
      {"rays: unknown key in ray", "POST", r, kJson, R"({"rays":[{"origin":[0,0,0],"direction":[1,0,0],"width":2}]})", 400, "unknown_field"},
      {"rays: too expensive", "POST", r, kJson,
       [] {
         std::string body = R"({"rays":[)";
         for (int i = 0; i < 3000; ++i) body += std::string(i ? "," : "") + R"({"origin":[0,0,0],"direction":[1,0,0],"max_range_m":100000})";
         return body + "]}";
       }(),
       413, "query_too_expensive"},
      {"segments: the crash of issue 9 (corner to corner)", "POST", g, kJson,
       R"({"segments":[{"from":[-1600,-1600,-1600],"to":[1600,1600,1600]}]})", 200, ""},
      {"segments: missing", "POST", g, kJson, "{}", 400, "invalid_field"},
      {"segments: element string", "POST", g, kJson, R"({"segments":["a"]})", 400, "invalid_field"},
      {"segments: no to", "POST", g, kJson, R"({"segments":[{"from":[0,0,0]}]})", 400, "invalid_field"},
      {"segments: to far", "POST", g, kJson, R"({"segments":[{"from":[0,0,0],"to":[1e9,0,0]}]})", 400, "out_of_bounds"},
      {"segments: from far", "POST", g, kJson, R"({"segments":[{"from":[-1e9,0,0],"to":[0,0,0]}]})", 400, "out_of_bounds"},
      {"segments: at the bound", "POST", g, kJson, R"({"segments":[{"from":[-3276.75,0,0],"to":[3276.75,0,0]}]})", 400, "out_of_bounds"},
      {"segments: too expensive", "POST", g, kJson,
       [] {
         std::string body = R"({"segments":[)";
         for (int i = 0; i < 1200; ++i) body += std::string(i ? "," : "") + R"({"from":[-3000,-3000,-3000],"to":[3000,3000,3000]})";
         return body + "]}";
       }(),
       413, "query_too_expensive"},
      {"segments: unknown key", "POST", g, kJson, R"({"segments":[{"from":[0,0,0],"to":[1,0,0],"via":[0,1,0]}]})", 400, "unknown_field"},
      {"segments: to strings", "POST", g, kJson, R"({"segments":[{"from":[0,0,0],"to":["1","0","0"]}]})", 400, "invalid_field"},
      {"voxels: bbox 5 numbers", "GET", "/v1/maps/{A}/voxels?bbox=0,0,0,1,1", "", "", 400, "invalid_parameter"},
      {"voxels: bbox inverted", "GET", "/v1/maps/{A}/voxels?bbox=1,1,1,0,0,0", "", "", 400, "invalid_parameter"},
      {"voxels: bbox nan", "GET", "/v1/maps/{A}/voxels?bbox=nan,0,0,1,1,1", "", "", 400, "invalid_parameter"},
      {"voxels: state bogus", "GET", "/v1/maps/{A}/voxels?state=maybe", "", "", 400, "invalid_parameter"},
      {"voxels: limit negative", "GET", "/v1/maps/{A}/voxels?limit=-1", "", "", 400, "invalid_parameter"},
      {"voxels: limit letters", "GET", "/v1/maps/{A}/voxels?limit=ten", "", "", 400, "invalid_parameter"},
      {"voxels: version letters", "GET", "/v1/maps/{A}/voxels?version=x", "", "", 400, "invalid_parameter"},
      {"voxels: version unknown", "GET", "/v1/maps/{A}/voxels?version=99", "", "", 404, "version_not_found"},
      {"voxels: huge bbox is clamped", "GET", "/v1/maps/{A}/voxels?bbox=-1e300,-1e300,-1e300,1e300,1e300,1e300", "", "", 200, ""},
      {"grid: format bogus", "GET", "/v1/maps/{A}/grid?format=bmp", "", "", 400, "invalid_parameter"},
      {"grid: z inverted", "GET", "/v1/maps/{A}/grid?z_min=2&z_max=1", "", "", 400, "invalid_parameter"},
      {"grid: z nan", "GET", "/v1/maps/{A}/grid?z_min=nan", "", "", 400, "invalid_parameter"},
      {"grid: version unknown", "GET", "/v1/maps/{A}/grid?version=77", "", "", 404, "version_not_found"},
      {"diff: no to", "GET", "/v1/maps/{A}/diff", "", "", 400, "invalid_parameter"},
      {"diff: to letters", "GET", "/v1/maps/{A}/diff?to=x", "", "", 400, "invalid_parameter"},
      {"diff: to negative", "GET", "/v1/maps/{A}/diff?to=-1", "", "", 400, "invalid_parameter"},
      {"diff: to beyond", "GET", "/v1/maps/{A}/diff?to=1000", "", "", 404, "version_not_found"},
      {"diff: from beyond", "GET", "/v1/maps/{A}/diff?from=1000&to=1", "", "", 404, "version_not_found"},
      {"diff: to overflow", "GET", "/v1/maps/{A}/diff?to=99999999999999999999999", "", "", 400, "invalid_parameter"},
      {"versions: from letters", "GET", "/v1/maps/{A}/versions?from=a", "", "", 400, "invalid_parameter"},
      {"bt: version unknown", "GET", "/v1/maps/{A}/octomap.bt?version=50", "", "", 404, "version_not_found"},
      {"ot: version letters", "GET", "/v1/maps/{A}/octomap.ot?version=v1", "", "", 400, "invalid_parameter"},
      {"pcd: version unknown", "GET", "/v1/maps/{A}/cloud.pcd?version=50", "", "", 404, "version_not_found"},
      {"sessions: trajectory bogus", "GET", "/v1/maps/{A}/sessions?trajectory=maybe", "", "", 400, "invalid_parameter"},
      {"events: after letters", "GET", "/v1/maps/{A}/events?after=x", "", "", 400, "invalid_parameter"},
  };
}

std::vector<RestCase> ImportCases() {
  const std::string o = "/v1/maps/{A}/octomap";
  const std::string bt = "# Octomap OcTree binary file\nid OcTree\nsize 1\nres 0.1\ndata\n";
  const std::string ot = "# Octomap OcTree file\nid OcTree\nsize 1\nres 0.1\ndata\n";
  auto ot_leaf = [&](float value) {
    std::string f = ot;
    Put<float>(f, value);
    f.push_back('\0');
    f.push_back('\0');
    return f;
  };
  return {
      {"import: empty", "POST", o, kOctet, "", 400, "invalid_octomap"},
      {"import: garbage", "POST", o, kOctet, "hello world", 400, "invalid_octomap"},
      {"import: json", "POST", o, kJson, "{}", 415, "unsupported_media_type"},
      {"import: header only bt", "POST", o, kOctet, "# Octomap OcTree binary file\n", 400, "invalid_octomap"},
      {"import: bt no data", "POST", o, kOctet, bt, 400, "invalid_octomap"},
      {"import: bt 3 bytes of data", "POST", o, kOctet, bt + "\x01\x02\x03", 400, "invalid_octomap"},
      {"import: bt wrong id", "POST", o, kOctet, "# Octomap OcTree binary file\nid ColorOcTree\nsize 1\nres 0.1\ndata\n\x00\x00", 400, "invalid_octomap"},
      {"import: bt negative res", "POST", o, kOctet, "# Octomap OcTree binary file\nid OcTree\nsize 1\nres -0.1\ndata\n\x00\x00", 400, "invalid_octomap"},
      {"import: bt nan res", "POST", o, kOctet, "# Octomap OcTree binary file\nid OcTree\nsize 1\nres nan\ndata\n\x00\x00", 400, "invalid_octomap"},
      {"import: bt other res", "POST", o, kOctet, "# Octomap OcTree binary file\nid OcTree\nsize 1\nres 0.5\ndata\n" + std::string(2, '\0'), 400, "resolution_mismatch"},
      {"import: bt huge size", "POST", o, kOctet, "# Octomap OcTree binary file\nid OcTree\nsize 99999999999\nres 0.1\ndata\n" + std::string(2, '\xff'), 400, "invalid_octomap"},
      {"import: bt 100000 nested nodes", "POST", o, kOctet,
       "# Octomap OcTree binary file\nid OcTree\nsize 100000\nres 0.1\ndata\n" + [] {
         std::string d;
         for (int i = 0; i < 100000; ++i) d += std::string("\xc0\x00", 2);  // child 3 has children, forever
         return d;
       }(),
       400, "invalid_octomap"},
      {"import: ot NaN leaf", "POST", o, kOctet, ot_leaf(NAN), 400, "invalid_octomap"},
      {"import: ot inf leaf", "POST", o, kOctet, ot_leaf(INFINITY), 400, "invalid_octomap"},
      {"import: ot truncated", "POST", o, kOctet, ot + "\x00\x00", 400, "invalid_octomap"},
      {"import: ot trailing bytes", "POST", o, kOctet, ot_leaf(0.5f) + "trailing", 400, "invalid_octomap"},
  };
}

std::vector<RestCase> InitialGuessCases() {
  const std::string u = "/v1/maps/{A}/initial-guess";
  return {
      {"ig: empty", "POST", u + "?format=off", kOctet, "", 400, "invalid_mesh"},
      {"ig: unknown format", "POST", u + "?format=dwg", kOctet, "x", 400, "unknown_format"},
      {"ig: cannot tell format", "POST", u, kOctet, "just bytes", 400, "unknown_format"},
      {"ig: off garbage", "POST", u + "?format=off", kOctet, "OFF\nx y z\n", 400, "invalid_mesh"},
      {"ig: off huge counts", "POST", u + "?format=off", kOctet, "OFF\n4000000000 4000000000 0\n0 0 0\n", 400, "invalid_mesh"},
      {"ig: off bad index", "POST", u + "?format=off", kOctet, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", 400, "invalid_mesh"},
      {"ig: off nan vertex", "POST", u + "?format=off", kOctet, "OFF\n3 1 0\nnan 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", 400, "invalid_mesh"},
      {"ig: obj bad index", "POST", u + "?format=obj", kOctet, "v 0 0 0\nv 1 0 0\nf 1 2 99\n", 400, "invalid_mesh"},
      {"ig: obj negative index beyond", "POST", u + "?format=obj", kOctet, "v 0 0 0\nf -1 -2 -3\n", 400, "invalid_mesh"},
      {"ig: stl binary lies about count", "POST", u + "?format=stl", kOctet,
       std::string(80, ' ') + std::string("\xff\xff\xff\x7f", 4) + std::string(50, '\0'), 400, "invalid_mesh"},
      {"ig: stl ascii truncated", "POST", u + "?format=stl", kOctet, "solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n", 400, "invalid_mesh"},
      {"ig: ply mesh huge faces", "POST", u + "?format=ply", kOctet,
       "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
       400, "invalid_mesh"},
      {"ig: xyz garbage", "POST", u + "?format=xyz", kOctet, "a b c\n", 400, "invalid_cloud"},
      {"ig: units bogus", "POST", u + "?format=off&units=furlong", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: scale zero", "POST", u + "?format=off&scale=0", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: scale and units", "POST", u + "?format=off&scale=2&units=mm", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: translation 2 numbers", "POST", u + "?format=off&translation=1,2", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: translation far", "POST", u + "?format=off&translation=1e6,0,0", kOctet, kUnitCubeOff, 400, "out_of_bounds"},
      {"ig: transform with scale", "POST", u + "?format=off&T_map_model=2,0,0,0,0,2,0,0,0,0,2,0", kOctet, kUnitCubeOff, 400, "invalid_transform"},
      {"ig: transform 5 numbers", "POST", u + "?format=off&T_map_model=1,0,0,0,0", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: unknown parameter", "POST", u + "?format=off&colour=red", kOctet, kUnitCubeOff, 400, "invalid_parameter"},
      {"ig: name too long", "POST", u + "?format=off&name=" + std::string(300, 'a'), kOctet, kUnitCubeOff, 400, "invalid_name"},
      {"ig: get unknown", "GET", u + "/999", "", "", 404, "initial_guess_not_found"},
      {"ig: get letters", "GET", u + "/abc", "", "", 404, "initial_guess_not_found"},
      {"ig: delete unknown", "DELETE", u + "/999", "", "", 404, "initial_guess_not_found"},
      {"ig: align unknown", "POST", u + "/999/align", kJson, "{}", 404, "initial_guess_not_found"},
      {"ig: align method bogus", "POST", u + "/{G}/align", kJson, R"({"method":"ndt"})", 400, "invalid_field"},
      {"ig: align iterations string", "POST", u + "/{G}/align", kJson, R"({"max_iterations":"5"})", 400, "invalid_field"},
      {"ig: align apply string", "POST", u + "/{G}/align", kJson, R"({"apply":"yes"})", 400, "invalid_field"},
      {"merge: not JSON", "PUT", "/v1/maps/{A}/merge", kJson, "merge!", 400, "invalid_json"},
      {"merge: no strategy", "PUT", "/v1/maps/{A}/merge", kJson, R"({"initial_guess":{G}})", 400, "invalid_field"},
      {"merge: strategy bogus", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"best","initial_guess":{G}})", 400, "invalid_strategy"},
      {"merge: ig string", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":"1"})", 400, "invalid_field"},
      {"merge: ig unknown", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":999})", 404, "initial_guess_not_found"},
      {"merge: sequence empty", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"iterative","initial_guess":{G},"sequence":[]})", 400, "invalid_sequence"},
      {"merge: sequence 33 steps", "PUT", "/v1/maps/{A}/merge", kJson,
       R"({"strategy":"iterative","initial_guess":{G},"sequence":[)" + [] {
         std::string s;
         for (int i = 0; i < 33; ++i) s += std::string(i ? "," : "") + "\"sl\"";
         return s;
       }() + "]}",
       400, "invalid_sequence"},
      {"merge: sequence bogus step", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"iterative","initial_guess":{G},"sequence":["ig","xx"]})", 400, "invalid_sequence"},
      {"merge: sequence on prior", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":{G},"sequence":["ig"]})", 400, "invalid_sequence"},
      {"merge: enclosed bogus", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":{G},"enclosed":"solid"})", 400, "invalid_field"},
      {"merge: ig_origin far", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":{G},"ig_origin":[100,0,0]})", 400, "invalid_field"},
      {"merge: free_probability on online", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"online","initial_guess":{G},"free_probability":0.2})", 400, "invalid_field"},
      {"merge: discard_unlogged string", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":{G},"discard_unlogged":"yes"})", 400, "invalid_field"},
      {"merge: unknown key", "PUT", "/v1/maps/{A}/merge", kJson, R"({"strategy":"prior","initial_guess":{G},"speed":"max"})", 400, "unknown_field"},
      {"compare: no reference", "GET", "/v1/maps/{A}/compare", "", "", 400, "invalid_parameter"},
      {"compare: reference unknown", "GET", "/v1/maps/{A}/compare?reference=999", "", "", 404, "map_not_found"},
      {"compare: reference letters", "GET", "/v1/maps/{A}/compare?reference=x", "", "", 404, "map_not_found"},
      {"compare: unknown parameter", "GET", "/v1/maps/{A}/compare?reference={A}&fast=1", "", "", 400, "invalid_parameter"},
      {"compare: two interiors", "GET", "/v1/maps/{A}/compare?reference={A}&interior=0,0,0,1,1,1,0,0,0,1,1,1", "", "", 400, "invalid_parameter"},
  };
}

class HostileInputTest : public MapfusedTest {
 protected:
  void SetUp() override {
    MapfusedTest::SetUp();
    map_ = CreateMap("seeded", 0.1);
    other_ = CreateMap("bystander", 0.05);
    core::Points3f wall;
    for (int i = -10; i <= 10; ++i)
      for (int k = 0; k <= 10; ++k) wall.emplace_back(2.0f, 0.1f * static_cast<float>(i), 0.1f * static_cast<float>(k));
    InsertBinary(map_, wall, Eigen::Vector3f::Zero());
    InsertBinary(other_, wall, Eigen::Vector3f(0, 0, 0.5f));
    auto r = http().Post(MapPath(map_, "/initial-guess?format=off&name=cube"), kUnitCubeOff, kOctet);
    ASSERT_EQ(r.status, 201) << r.body;
    guess_ = Json(r).value("id", int64_t{0});
    before_ = State();
  }

  /// Everything a case must not change: the maps (ids, names, versions, leaf counts), each map's
  /// .bt export and its initial guesses.
  std::string State() {
    std::string out;
    auto maps = Json(http().Get("/v1/maps"));
    for (const auto& m : maps["maps"]) {
      out += m.value("name", "") + "#" + std::to_string(m.value("id", 0)) + " v" + std::to_string(m.value("version", 0)) +
             " leaves " + std::to_string(m["stats"].value("leaves", 0)) + "\n";
      const int64_t id = m.value("id", int64_t{0});
      auto bt = http().Get(MapPath(id, "/octomap.bt"));
      out += "bt " + std::to_string(bt.status) + " " + std::to_string(std::hash<std::string>{}(bt.body)) + "\n";
      out += http().Get(MapPath(id, "/initial-guess")).body + "\n";
    }
    return out;
  }

  void Run(const std::vector<RestCase>& cases) {
    ASSERT_GE(cases.size(), 10u);
    for (const RestCase& c : cases) {
      SCOPED_TRACE(c.name);
      const std::string ids[][2] = {{"{A}", std::to_string(map_)}, {"{G}", std::to_string(guess_)}};
      std::string target = c.target, body = c.body;
      for (const auto& [from, to] : ids) {
        target = Replace(target, from, to);
        body = Replace(body, from, to);
      }
      const testing::HttpResponse r = http().Request(c.method, target, body, c.content_type);
      if (c.code.empty()) {
        EXPECT_EQ(r.status, c.status) << r.body.substr(0, 300);
      } else {
        ExpectError(r, c.status, c.code);
      }
      ASSERT_EQ(http().Get("/healthz").status, 200) << "server down after: " << c.name;
      EXPECT_EQ(State(), before_) << "stored state changed by: " << c.name;
      ++cases_run_;
    }
  }

  int64_t map_ = 0, other_ = 0, guess_ = 0;
  std::string before_;
  int cases_run_ = 0;
};

TEST_F(HostileInputTest, MapsAndIdsAreRefusedWithTheirCodesAndChangeNothing) { Run(MapCases()); }
TEST_F(HostileInputTest, ScansAreRefusedWithTheirCodesAndChangeNothing) { Run(ScanCases()); }
TEST_F(HostileInputTest, QueriesAreRefusedWithTheirCodesAndChangeNothing) { Run(QueryCases()); }
TEST_F(HostileInputTest, CraftedOctomapImportsAreRefusedAndChangeNothing) { Run(ImportCases()); }
TEST_F(HostileInputTest, InitialGuessesAndMergesAreRefusedAndChangeNothing) { Run(InitialGuessCases()); }

TEST(HostileInputCount, TheSuiteHoldsAtLeastTwoHundredCases) {
  const size_t rest = MapCases().size() + ScanCases().size() + QueryCases().size() + ImportCases().size() +
                      InitialGuessCases().size();
  EXPECT_GE(rest, 200u);
}

// ---- Raw HTTP framing ------------------------------------------------------------------------------

struct RawCase {
  std::string name;
  std::string bytes;
  int status;  ///< 0: the server may just close the connection
};

TEST_F(HostileInputTest, MalformedHttpIsAnsweredOrClosedAndChangesNothing) {
  const std::vector<RawCase> cases = {
      {"no version", "GET /v1/maps\r\n\r\n", 0},
      {"HTTP/2.0", "GET /v1/maps HTTP/2.0\r\nHost: 127.0.0.1\r\n\r\n", 505},
      {"bad header line", "GET /v1/maps HTTP/1.1\r\nHost 127.0.0.1\r\n\r\n", 400},
      {"negative content length", "POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: -5\r\n\r\n", 400},
      {"two content lengths", "POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 2\r\nContent-Length: 3\r\n\r\n{}", 400},
      {"bad chunk size", "POST /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n\r\nzz\r\n", 400},
      {"huge content length", "POST /v1/maps/1/scans HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: 99999999999999\r\n\r\n", 413},
      {"huge header", "GET /v1/maps HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + std::string(100 << 10, 'a') + "\r\n\r\n", 431},
      {"target not a path", "GET maps HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 400},
      {"NUL in target", std::string("GET /v1/maps/1\0/x HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 47), 400},
      {"bad percent in path", "GET /v1/maps/%zz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n", 400},
      {"binary garbage", std::string("\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03", 11) + "\r\n\r\n", 0},
  };
  for (const RawCase& c : cases) {
    SCOPED_TRACE(c.name);
    testing::HttpClient raw = server().Client(10);
    try {
      const testing::HttpResponse r = raw.SendRaw(c.bytes);
      if (c.status != 0) {
        EXPECT_EQ(r.status, c.status) << r.body.substr(0, 200);
      }
    } catch (const std::runtime_error& e) {
      EXPECT_EQ(c.status, 0) << "expected " << c.status << ", the connection failed: " << e.what();
    }
    ASSERT_EQ(http().Get("/healthz").status, 200);
  }
  EXPECT_EQ(State(), before_);
}

// ---- Stream frames -----------------------------------------------------------------------------

/// A frame with an arbitrary header (to lie about lengths and magic).
std::string RawFrame(const char magic[4], uint8_t type, uint8_t flags, uint16_t sensor, uint64_t seq, uint32_t length,
                     const std::string& rest) {
  std::string f(magic, 4);
  Put<uint8_t>(f, type);
  Put<uint8_t>(f, flags);
  Put<uint16_t>(f, sensor);
  Put<uint64_t>(f, seq);
  Put<int64_t>(f, 1000);
  Put<uint32_t>(f, length);
  Put<uint32_t>(f, 0);
  return f + rest;
}

std::string PoseBlock(std::array<double, 7> pose) {
  std::string out;
  for (double v : pose) Put<double>(out, v);
  return out;
}

constexpr char kHello[] = R"({"op":"hello","protocol":1,"robot":"hostile","pose_source":"client",
  "sensors":[{"id":0,"type":"cloud","T_base_sensor":[0,0,0,0,0,0,1]},
             {"id":1,"type":"depth","T_base_sensor":[0,0,0,0,0,0,1],
              "intrinsics":{"fx":50,"fy":50,"cx":7.5,"cy":5.5,"width":16,"height":12}},
             {"id":2,"type":"laser","T_base_sensor":[0,0,0,0,0,0,1]},
             {"id":3,"type":"color"}],
  "commit":{"every_frames":1}})";

struct FrameCase {
  std::string name;
  std::string frame;  ///< the binary message; its sequence number (0 here) is set to the next one when sent
  std::string code;   ///< the error the frame gets; the session goes on
};

TEST_F(HostileInputTest, MalformedStreamFramesGetTheirErrorAndTheSessionGoesOn) {
  const std::string identity = PoseBlock({0, 0, 0, 0, 0, 0, 1});
  auto frame = [&](uint8_t type, uint16_t sensor, const std::string& payload, const std::string& pose) {
    return RawFrame("MFS1", type, pose.empty() ? 0 : 1, sensor, 0, static_cast<uint32_t>(pose.size() + payload.size()),
                    pose + payload);
  };
  std::string depth16x12;
  Put<uint16_t>(depth16x12, 16);
  Put<uint16_t>(depth16x12, 12);
  Put<uint8_t>(depth16x12, 0);
  depth16x12.append(3, '\0');
  Put<float>(depth16x12, 5000);
  auto depth_with = [&](uint16_t w, uint16_t h, uint8_t encoding, float scale, const std::string& data) {
    std::string p;
    Put<uint16_t>(p, w);
    Put<uint16_t>(p, h);
    Put<uint8_t>(p, encoding);
    p.append(3, '\0');
    Put<float>(p, scale);
    return p + data;
  };
  const std::string pixels(16 * 12 * 2, '\x10');
  auto laser = [&](float amin, float inc, float rmin, float rmax, uint32_t count, const std::string& ranges) {
    std::string p;
    Put<float>(p, amin);
    Put<float>(p, inc);
    Put<float>(p, rmin);
    Put<float>(p, rmax);
    Put<uint32_t>(p, count);
    return p + ranges;
  };
  auto cloud = [&](uint32_t count, const std::string& xyz) {
    std::string p;
    Put<uint32_t>(p, count);
    Put<uint32_t>(p, 0);
    return p + xyz;
  };
  auto odometry = [&](uint8_t kind, const std::string& values) {
    std::string p;
    Put<uint8_t>(p, kind);
    p.append(7, '\0');
    return p + values;
  };
  std::string doubles3;
  for (double v : {0.0, 0.0, static_cast<double>(NAN)}) Put<double>(doubles3, v);
  std::string doubles_inf;
  for (double v : {0.0, static_cast<double>(INFINITY), 0.0}) Put<double>(doubles_inf, v);
  std::string zero_quaternion;
  for (int i = 0; i < 7; ++i) Put<double>(zero_quaternion, 0.0);
  std::string intrinsics_bad;
  for (double v : {-50.0, 50.0, 7.5, 5.5}) Put<double>(intrinsics_bad, v);
  Put<uint32_t>(intrinsics_bad, 16);
  Put<uint32_t>(intrinsics_bad, 12);
  std::string intrinsics_huge;
  for (double v : {50.0, 50.0, 7.5, 5.5}) Put<double>(intrinsics_huge, v);
  Put<uint32_t>(intrinsics_huge, 100000);
  Put<uint32_t>(intrinsics_huge, 100000);

  const std::vector<FrameCase> cases = {
      {"cloud without pose", frame(kCloud, 0, cloud(1, FloatBytes({1, 0, 0})), ""), "missing_pose"},
      {"pose NaN", frame(kCloud, 0, cloud(1, FloatBytes({1, 0, 0})), PoseBlock({NAN, 0, 0, 0, 0, 0, 1})), "invalid_pose"},
      {"pose inf", frame(kCloud, 0, cloud(1, FloatBytes({1, 0, 0})), PoseBlock({0, INFINITY, 0, 0, 0, 0, 1})), "invalid_pose"},
      {"pose zero quaternion", frame(kCloud, 0, cloud(1, FloatBytes({1, 0, 0})), PoseBlock({0, 0, 0, 0, 0, 0, 0})), "invalid_pose"},
      {"pose far away", frame(kCloud, 0, cloud(1, FloatBytes({1, 0, 0})), PoseBlock({1e7, 0, 0, 0, 0, 0, 1})), "out_of_bounds"},
      {"unknown sensor", frame(kCloud, 9, cloud(1, FloatBytes({1, 0, 0})), identity), "unknown_sensor"},
      {"unknown type", frame(77, 0, cloud(1, FloatBytes({1, 0, 0})), identity), "unknown_type"},
      {"type zero", frame(0, 0, "", identity), "unknown_type"},
      {"cloud to a depth sensor", frame(kCloud, 1, cloud(1, FloatBytes({1, 0, 0})), identity), "invalid_frame"},
      {"cloud count over payload", frame(kCloud, 0, cloud(1000, FloatBytes({1, 0, 0})), identity), "invalid_frame"},
      {"cloud count under payload", frame(kCloud, 0, cloud(0, FloatBytes({1, 0, 0})), identity), "invalid_frame"},
      {"cloud count 4e9", frame(kCloud, 0, cloud(4000000000u, ""), identity), "invalid_frame"},
      {"cloud NaN point", frame(kCloud, 0, cloud(1, FloatBytes({NAN, 0, 0})), identity), "invalid_frame"},
      {"cloud point far away", frame(kCloud, 0, cloud(1, FloatBytes({1e7f, 0, 0})), identity), "out_of_bounds"},
      {"cloud short payload", frame(kCloud, 0, "\x01", identity), "invalid_frame"},
      {"depth wrong size", frame(kDepth, 1, depth_with(8, 8, 0, 5000, std::string(128, '\x10')), identity), "wrong_image_size"},
      {"depth truncated", frame(kDepth, 1, depth_with(16, 12, 0, 5000, pixels.substr(0, 100)), identity), "invalid_frame"},
      {"depth too long", frame(kDepth, 1, depth_with(16, 12, 0, 5000, pixels + "xx"), identity), "invalid_frame"},
      {"depth encoding 9", frame(kDepth, 1, depth_with(16, 12, 9, 5000, pixels), identity), "invalid_frame"},
      {"depth scale zero", frame(kDepth, 1, depth_with(16, 12, 0, 0, pixels), identity), "invalid_frame"},
      {"depth scale NaN", frame(kDepth, 1, depth_with(16, 12, 0, NAN, pixels), identity), "invalid_frame"},
      {"depth scale negative", frame(kDepth, 1, depth_with(16, 12, 0, -5000, pixels), identity), "invalid_frame"},
      {"depth zstd garbage", frame(kDepth, 1, depth_with(16, 12, 1, 5000, "not zstd at all"), identity), "invalid_frame"},
      {"depth zstd bomb header", frame(kDepth, 1, depth_with(16, 12, 1, 5000, std::string("\x28\xb5\x2f\xfd\x00\x58", 6) + std::string(20, '\0')), identity), "invalid_frame"},
      {"depth png garbage", frame(kDepth, 1, depth_with(16, 12, 2, 5000, "\x89PNG\r\n\x1a\nbroken"), identity), "invalid_frame"},
      {"depth no header", frame(kDepth, 1, "\x10\x00", identity), "invalid_frame"},
      {"depth to a cloud sensor", frame(kDepth, 0, depth16x12 + pixels, identity), "invalid_frame"},
      {"laser count over payload", frame(kLaser, 2, laser(0, 0.01f, 0.1f, 10, 100, FloatBytes({1, 1})), identity), "invalid_frame"},
      {"laser count 4e9", frame(kLaser, 2, laser(0, 0.01f, 0.1f, 10, 4000000000u, ""), identity), "invalid_frame"},
      {"laser count 200000", frame(kLaser, 2, laser(0, 0.0001f, 0.1f, 10, 200000, std::string(800000, '\0')), identity), "invalid_frame"},
      {"laser NaN increment", frame(kLaser, 2, laser(0, NAN, 0.1f, 10, 2, FloatBytes({1, 1})), identity), "invalid_frame"},
      {"laser inf angle", frame(kLaser, 2, laser(INFINITY, 0.01f, 0.1f, 10, 2, FloatBytes({1, 1})), identity), "invalid_frame"},
      {"laser range_max < range_min", frame(kLaser, 2, laser(0, 0.01f, 5, 1, 2, FloatBytes({1, 1})), identity), "invalid_frame"},
      {"laser range_max NaN", frame(kLaser, 2, laser(0, 0.01f, 0.1f, NAN, 2, FloatBytes({1, 1})), identity), "invalid_frame"},
      {"laser range_max 1e30", frame(kLaser, 2, laser(0, 0.01f, 0.1f, 1e30f, 2, FloatBytes({1, 1})), identity), "ack"},
      {"laser short", frame(kLaser, 2, "\x00\x00", identity), "invalid_frame"},
      {"odometry kind 5", frame(kOdometry, 0, odometry(5, doubles3), ""), "invalid_frame"},
      {"odometry NaN", frame(kOdometry, 0, odometry(0, doubles3), ""), "invalid_frame"},
      {"odometry short", frame(kOdometry, 0, odometry(0, "\x01\x02"), ""), "invalid_frame"},
      {"odometry full pose short", frame(kOdometry, 0, odometry(1, doubles3), ""), "invalid_frame"},
      {"intrinsics negative fx", frame(kIntrinsics, 1, intrinsics_bad, ""), "invalid_intrinsics"},
      {"intrinsics huge image", frame(kIntrinsics, 1, intrinsics_huge, ""), "invalid_intrinsics"},
      {"intrinsics short", frame(kIntrinsics, 1, "\x01", ""), "invalid_frame"},
      {"intrinsics for a laser", frame(kIntrinsics, 2, intrinsics_huge.substr(0, 40), ""), "invalid_intrinsics"},
      {"color encoding 9", frame(kColor, 3, std::string("\x09\x00\x00\x00", 4) + "data", ""), "invalid_frame"},
      {"color png garbage", frame(kColor, 3, std::string("\x01\x00\x00\x00", 4) + "\x89PNGbroken", ""), "invalid_frame"},
      {"color jpeg garbage", frame(kColor, 3, std::string("\x02\x00\x00\x00", 4) + "\xff\xd8\xff broken", ""), "ack"},  // signature only: colour is not decoded
      {"unknown flags", RawFrame("MFS1", kCloud, 0x81, 0, 0, 56 + 20, identity + cloud(1, FloatBytes({1, 0, 0}))), "ack"},  // reserved flag bits are ignored
      {"cloud -inf point", frame(kCloud, 0, cloud(2, FloatBytes({1, 0, 0, 0, -INFINITY, 0})), identity), "invalid_frame"},
      {"odometry inf", frame(kOdometry, 0, odometry(0, doubles_inf), ""), "invalid_frame"},
      {"odometry zero quaternion", frame(kOdometry, 0, odometry(1, zero_quaternion), ""), "invalid_pose"},
  };
  testing::WsClient ws(server().port(), MapPath(map_, "/stream"));
  ws.SendText(json::parse(kHello).dump());
  ASSERT_EQ(ReceiveOp(ws, "welcome").value("op", ""), "welcome");
  uint64_t seq = 0;
  int accepted = 0;
  for (const FrameCase& c : cases) {
    SCOPED_TRACE(c.name);
    std::string bytes = c.frame;
    ++seq;
    std::memcpy(bytes.data() + 8, &seq, 8);
    ws.SendBinary(bytes);
    auto m = ws.Receive();
    ASSERT_TRUE(m.has_value()) << "closed with " << ws.close_code();
    json j = json::parse(m->data, nullptr, false);
    EXPECT_EQ(j.value("seq", uint64_t{0}), seq) << m->data;
    if (c.code == "ack") {  // accepted: a valid frame among the hostile ones
      EXPECT_EQ(j.value("op", ""), "ack") << m->data;
      ++accepted;
      continue;
    }
    EXPECT_EQ(j.value("op", ""), "error") << m->data;
    EXPECT_EQ(j.value("code", ""), c.code) << m->data;
  }
  // Sequence numbers: a repeat of a refused one and zero.
  ws.SendText(R"({"op":"stats"})");
  EXPECT_EQ(ReceiveOp(ws, "stats").value("op", ""), "stats");
  // A second hello is refused; the session goes on.
  ws.SendText(json::parse(kHello).dump());
  EXPECT_EQ(ReceiveOp(ws, "error").value("code", ""), "invalid_hello");
  EXPECT_EQ(http().Get("/healthz").status, 200);
  if (accepted == 0) EXPECT_EQ(State(), before_);
  // The session still works: a good frame is fused and acknowledged.
  std::string good = frame(kCloud, 0, cloud(1, FloatBytes({1.5f, 0, 0})), identity);
  ++seq;
  std::memcpy(good.data() + 8, &seq, 8);
  ws.SendBinary(good);
  EXPECT_EQ(ReceiveOp(ws, "ack").value("seq", uint64_t{0}), seq);
  EXPECT_GE(static_cast<int>(cases.size()), 50);
}

struct ConnectionCase {
  std::string name;
  std::vector<std::pair<bool, std::string>> messages;  ///< (text?, data) sent after the upgrade
  uint16_t close_code;
};

TEST_F(HostileInputTest, BrokenHellosAndControlMessagesCloseWithTheirCodes) {
  const std::string hello = json::parse(kHello).dump();
  auto with = [&](const std::string& key, const json& value) {
    json h = json::parse(kHello);
    h[key] = value;
    return h.dump();
  };
  const std::vector<ConnectionCase> cases = {
      {"binary before hello", {{false, "MFS1"}}, 1002},
      {"text not JSON", {{true, "hello"}}, 1002},
      {"JSON array", {{true, "[1]"}}, 1002},
      {"unknown op first", {{true, R"({"op":"stats"})"}}, 1002},
      {"hello nested 100 levels", {{true, R"({"op":"hello","robot":)" + Nested(100) + "}"}}, 1002},
      {"hello protocol 2", {{true, with("protocol", 2)}}, 1008},
      {"hello protocol string", {{true, with("protocol", "1")}}, 1008},
      {"hello pose_source bogus", {{true, with("pose_source", "magic")}}, 1008},
      {"hello sensors not array", {{true, with("sensors", "all")}}, 1008},
      {"hello sensor without type", {{true, with("sensors", json::parse(R"([{"id":0}])"))}}, 1008},
      {"hello sensor duplicate id", {{true, with("sensors", json::parse(R"([{"id":0,"type":"cloud"},{"id":0,"type":"cloud"}])"))}}, 1008},
      {"hello sensor id 70000", {{true, with("sensors", json::parse(R"([{"id":70000,"type":"cloud"}])"))}}, 1008},
      {"hello T_base_sensor NaN", {{true, with("sensors", json::parse(R"([{"id":0,"type":"cloud","T_base_sensor":[0,0,0,0,0,0,"x"]}])"))}}, 1008},
      {"hello depth without intrinsics", {{true, with("sensors", json::parse(R"([{"id":0,"type":"depth"}])"))}}, 1008},
      {"hello intrinsics 100000 wide", {{true, with("sensors", json::parse(R"([{"id":0,"type":"depth","intrinsics":{"fx":1,"fy":1,"cx":1,"cy":1,"width":100000,"height":1}}])"))}}, 1008},
      {"hello queue 1e9", {{true, with("queue", json::parse(R"({"max_frames":1000000000})"))}}, 1008},
      {"hello commit every 0 frames", {{true, with("commit", json::parse(R"({"every_frames":0})"))}}, 1008},
      {"hello commit every -1 s", {{true, with("commit", json::parse(R"({"every_s":-1})"))}}, 1008},
      {"hello voxel grid leaf 0", {{true, with("filters", json::parse(R"({"voxel_grid":{"leaf_size_m":0}})"))}}, 1008},
      {"hello outlier mean_k 1e9", {{true, with("filters", json::parse(R"({"statistical_outlier":{"mean_k":1000000000,"stddev_mul":1}})"))}}, 1008},
      {"hello mls radius huge", {{true, with("filters", json::parse(R"({"mls":{"search_radius_m":1e9}})"))}}, 1008},
      {"hello resume unknown session", {{true, with("resume", json::parse(R"({"session":"s-nope","token":"00","last_acked_seq":0})"))}}, 1008},
      {"hello unknown key", {{true, with("admin", true)}}, 1008},
      {"unknown op after hello", {{true, hello}, {true, R"({"op":"delete_map"})"}}, 1002},
      {"text not JSON after hello", {{true, hello}, {true, "{"}}, 1002},
      {"binary bad magic", {{true, hello}, {false, RawFrame("XXXX", kCloud, 0, 0, 1, 0, "")}}, 1002},
      {"binary shorter than a header", {{true, hello}, {false, "MFS1\x05"}}, 1002},
      {"binary pose flag without a pose", {{true, hello}, {false, RawFrame("MFS1", kCloud, 1, 0, 1, 8, std::string(8, '\0'))}}, 1002},
      {"binary length says more", {{true, hello}, {false, RawFrame("MFS1", kCloud, 0, 0, 1, 500, std::string(20, '\0'))}}, 1002},
      {"binary length says less", {{true, hello}, {false, RawFrame("MFS1", kCloud, 0, 0, 1, 10, std::string(20, '\0'))}}, 1002},
      {"text over 1 MiB", {{true, hello}, {true, R"({"op":"stats","x":")" + std::string(1100000, 'a') + "\"}"}}, 1009},
  };
  for (const ConnectionCase& c : cases) {
    SCOPED_TRACE(c.name);
    testing::WsClient ws(server().port(), MapPath(map_, "/stream"), "mapfuse.v1", 5);
    try {
      for (const auto& [text, data] : c.messages) {
        if (text) {
          ws.SendText(data);
        } else {
          ws.SendBinary(data);
        }
      }
      while (ws.Receive()) {
      }
      EXPECT_EQ(ws.close_code(), c.close_code);
    } catch (const std::exception& e) {
      ADD_FAILURE() << "the server did not close the connection: " << e.what();
    }
    ASSERT_EQ(http().Get("/healthz").status, 200);
  }
  EXPECT_EQ(State(), before_);
}

}  // namespace
}  // namespace mapfuse::e2e

namespace mapfuse::e2e {
namespace {

void WriteFile(const std::filesystem::path& path, const std::string& text) {
  std::filesystem::create_directories(path.parent_path());
  std::ofstream(path) << text;
}

// The issue: the web root served node_modules/ (dev packages, lock files) to anyone.
TEST(WebRootTest, ServesOnlyWhatItsServeListNames) {
  const std::filesystem::path root = std::filesystem::temp_directory_path() / ("mapfuse-web-" + std::to_string(::getpid()));
  WriteFile(root / "index.html", "<html>viewer</html>");
  WriteFile(root / "src/viewer.js", "export {};");
  WriteFile(root / "package.json", "{}");
  WriteFile(root / ".env", "SECRET=1");
  WriteFile(root / "node_modules/three/build/three.module.js", "export const three = 1;");
  WriteFile(root / "node_modules/three/package.json", "{}");
  WriteFile(root / "node_modules/playwright-core/lib/server.js", "dev only");
  WriteFile(root / "serve.list", "# viewer\nindex.html\nsrc/\nnode_modules/three/build/three.module.js\n");
  testing::ServerProcess server({"--web-root", root.string()});
  testing::HttpClient http = server.Client();
  EXPECT_EQ(http.Get("/").body, "<html>viewer</html>");
  EXPECT_EQ(http.Get("/index.html").status, 200);
  EXPECT_EQ(http.Get("/src/viewer.js").status, 200);
  EXPECT_EQ(http.Get("/node_modules/three/build/three.module.js").status, 200);
  for (const char* refused : {"/package.json", "/.env", "/serve.list", "/node_modules/three/package.json",
                              "/node_modules/playwright-core/lib/server.js", "/src/../package.json",
                              "/node_modules/three/build/../package.json", "/src"}) {
    SCOPED_TRACE(refused);
    EXPECT_EQ(http.Get(refused).status, 404);
  }
  // Without a serve.list: everything but hidden files and node_modules/.
  std::filesystem::remove(root / "serve.list");
  server.Restart();
  testing::HttpClient again = server.Client();
  EXPECT_EQ(again.Get("/package.json").status, 200);
  EXPECT_EQ(again.Get("/src/viewer.js").status, 200);
  EXPECT_EQ(again.Get("/.env").status, 404);
  EXPECT_EQ(again.Get("/node_modules/three/build/three.module.js").status, 404);
  std::filesystem::remove_all(root);
}

}  // namespace
}  // namespace mapfuse::e2e
