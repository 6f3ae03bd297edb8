#pragma once
// The capture half of a scan: lights on -> home (when configured) -> for
// each stop: move, settle, grab -> park -> lights off. Every way out leaves
// the lights off and, after a device failure, the rail stopped; the outcome
// says which step failed and why. No exception escapes for a device that
// fails: that is an expected event, recorded with the scan.

#include "capwatch/daemon/config.h"
#include "capwatch/drivers/camera.h"
#include "capwatch/drivers/gpio.h"
#include "capwatch/drivers/rail.h"

#include <functional>
#include <string>
#include <vector>

namespace capwatch::app {

struct CapturedFrame {
    drivers::FramePtr frame;
    double rail_mm = 0;            // where the rail said it was
    std::string captured_at;       // ISO 8601 UTC
};

struct CaptureOutcome {
    std::string status = "ok";     // ok | partial (frames whole, park failed) | failed
    std::string reason;            // the failing step and what the device said
    std::vector<CapturedFrame> frames;
    double seconds = 0;
};

struct CaptureHooks {
    // Asked before each step: a reason to stop (a door switch, SIGTERM), or empty.
    std::function<std::string()> abort_reason;
    // Called after each step that made progress (the watchdog is fed from here).
    std::function<void(const std::string& step)> progress;
};

CaptureOutcome capture_scan(drivers::Rail& rail, drivers::Camera& camera, drivers::Light& light,
                            const Config& config, const CaptureHooks& hooks = {});

} // namespace capwatch::app
