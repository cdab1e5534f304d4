// The streaming session's hello (docs/protocol.md): a text message parsed as the connection does
// (nesting refused beyond 32 levels, no exceptions from the parser) and validated by ParseHello
// (api/src/stream_session.h, private to mapfuse_api); the filters an accepted hello asks for then
// run on a small cloud, as the session's worker runs them on every frame.
#include <nlohmann/json.hpp>

#include "fuzz_util.h"
#include "stream_session.h"

using namespace mapfuse;

namespace {

constexpr int kMaxJsonDepth = 32;  // as stream_session.cpp's Connection::OnText

// A 8 x 8 patch of a wall 2 m ahead with a few outliers: something for every filter to do.
core::Points3f SmallCloud() {
  core::Points3f points;
  for (int i = 0; i < 8; ++i) {
    for (int j = 0; j < 8; ++j)
      points.emplace_back(0.05f * i, 0.05f * j, 2.0f + 0.002f * ((i * 7 + j * 3) % 5));
  }
  points.emplace_back(1.0f, 1.0f, 0.5f);
  points.emplace_back(-1.0f, 0.3f, 4.0f);
  return points;
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string_view text = fuzz::AsView(data, size);
  bool too_deep = false;
  const nlohmann::json message = nlohmann::json::parse(
      text,
      [&](int depth, nlohmann::json::parse_event_t, nlohmann::json&) {
        too_deep = too_deep || depth > kMaxJsonDepth;
        return !too_deep;
      },
      false);
  if (too_deep || !message.is_object()) return 0;
  fuzz::ExpectCleanRejection([&] {
    const api::SessionConfig config = api::ParseHello(message);
    if (config.sensors.empty()) fuzz::Fail("accepted a hello without sensors");
    for (const auto& [id, sensor] : config.sensors) {
      if (sensor.type == api::SensorType::kDepth) core::Validate(sensor.intrinsics);
      if (!std::isfinite(sensor.min_range_m) || !std::isfinite(sensor.max_range_m) ||
          sensor.min_range_m < 0 || sensor.max_range_m < 0) {
        fuzz::Fail("accepted a sensor range that is not finite >= 0");
      }
      if (!sensor.T_base_sensor.matrix().allFinite()) fuzz::Fail("accepted a non-finite sensor pose");
    }
    if (!config.T_map_odom.matrix().allFinite()) fuzz::Fail("accepted a non-finite T_map_odom");
    if (config.commit_every_frames == 0 || config.queue_max_frames == 0)
      fuzz::Fail("accepted an empty batch or queue");
    static const core::Points3f kCloud = SmallCloud();
    for (const auto& p : core::ApplyCloudFilters(kCloud, config.filters)) {
      if (!p.allFinite()) fuzz::Fail("filters made a non-finite point");
    }
  });
  return 0;
}
