#include "mapfuse/rbpf/options.h"

#include <gtest/gtest.h>

#include <limits>

#include "mapfuse/core/error.h"
#include "testing/expect_error.h"

namespace mapfuse::rbpf {
namespace {

TEST(RbpfOptionsTest, DefaultsAreValid) { EXPECT_NO_THROW(Validate(RbpfOptions{})); }

// Malformed options: each names its field.
TEST(RbpfOptionsTest, BadFieldIsNamed) {
  const auto expect_field = [](const RbpfOptions& o, const char* field) {
    try {
      Validate(o);
      FAIL() << "expected a failure naming " << field;
    } catch (const core::Error& e) {
      EXPECT_EQ(e.reason(), "invalid_rbpf_options");
      EXPECT_EQ(e.code(), core::ErrorCode::kInvalidArgument);
      EXPECT_NE(std::string(e.what()).find(field), std::string::npos) << e.what();
    }
  };
  RbpfOptions o;
  o.particles = 0;
  expect_field(o, "particles");
  o = {};
  o.resolution_m = std::numeric_limits<double>::quiet_NaN();
  expect_field(o, "resolution_m");
  o = {};
  o.matcher.kernel_size = 9;
  expect_field(o, "matcher.kernel_size");
  o = {};
  o.motion.alpha3 = -1.0;
  expect_field(o, "motion.alpha3");
  o = {};
  o.resample_threshold = 1.5;
  expect_field(o, "resample_threshold");
  o = {};
  o.log_odds_miss = 0.1;
  expect_field(o, "log_odds_miss");
  o = {};
  o.T_base_laser.theta_rad = std::numeric_limits<double>::infinity();
  expect_field(o, "T_base_laser");
}

}  // namespace
}  // namespace mapfuse::rbpf
