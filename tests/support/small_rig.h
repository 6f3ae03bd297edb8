#pragma once
// The small simulated camera the CLI and daemon tests run on: a quarter of
// the ZED's resolution with the same field of view, so a scan takes about
// a second.

namespace capwatch::testing {

inline constexpr const char* kSmallCamera = R"(camera:
  width: 320
  height: 180
  fx: 173.25
  fy: 173.25
  cx: 159.5
  cy: 89.5
stitch:
  strip_px: 25
  mm_per_px: 4.0
)";

} // namespace capwatch::testing
