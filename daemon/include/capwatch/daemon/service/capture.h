#pragma once
// The capture half of a scan, as a state machine: lights on -> home (when
// configured) -> for each stop: move (the driver waits for idle), settle,
// grab -> park -> lights off -> done, the order: the light stays on
// while the rail moves, so a person at the bed sees it moving. Any step that
// throws leads to failed: the rail
// is stopped, the lights are off, and the outcome names the step and what
// the device said. No exception escapes for a device that fails: that is an
// expected event, recorded with the scan.

#include "capwatch/daemon/common/config.h"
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
};

struct CaptureOutcome {
    std::string status = "ok";     // ok | partial (frames whole, park failed) | failed
    std::string reason;            // the failing step and what the device said
    std::vector<CapturedFrame> frames;
    double seconds = 0;
};

enum class CaptureStep { LightsOn, Home, Move, Settle, Grab, Park, LightsOff, Done };
const char* to_string(CaptureStep step);

struct CaptureHooks {
    // Asked before each step: a reason to stop (a door switch, SIGTERM), or empty.
    std::function<std::string()> abort_reason;
    // Called on entering each step, with its text ("stop 3 (180.0 mm): grab"):
    // each call means the step before it completed (the watchdog is fed from
    // here, and the API shows it).
    std::function<void(const std::string& step)> progress;
    // After an abort: whether the rail may go to its park position (the
    // daemon stopping: yes; a door open or an e-stop: never move). Aborts
    // come between steps, with the rail idle, so nothing needs stopping.
    std::function<bool()> may_park;
};

CaptureOutcome capture_scan(drivers::Rail& rail, drivers::Camera& camera, drivers::Light& light,
                            const Config& config, const CaptureHooks& hooks = {});

} // namespace capwatch::app
