#include "capwatch/daemon/service/capture.h"

#include "capwatch/storage/crash_point.h"

#include <chrono>
#include <cstdio>
#include <optional>
#include <thread>

namespace capwatch::app {

namespace {

// Thrown inside capture_scan only, to leave the stop loop with a reason.
struct Aborted {
    std::string reason;
};

std::string mm_text(double mm) {
    char b[32];
    std::snprintf(b, sizeof b, "%.1f mm", mm);
    return b;
}

} // namespace

const char* to_string(CaptureStep step) {
    switch (step) {
    case CaptureStep::LightsOn: return "lights on";
    case CaptureStep::Home: return "home";
    case CaptureStep::Move: return "move";
    case CaptureStep::Settle: return "settle";
    case CaptureStep::Grab: return "grab";
    case CaptureStep::LightsOff: return "lights off";
    case CaptureStep::Park: return "park";
    case CaptureStep::Done: return "done";
    }
    return "?";
}

CaptureOutcome capture_scan(drivers::Rail& rail, drivers::Camera& camera, drivers::Light& light,
                            const Config& config, const CaptureHooks& hooks) {
    using Clock = std::chrono::steady_clock;
    const auto t0 = Clock::now();
    CaptureOutcome out;
    const RailConfig& r = config.rail;
    const auto timeout = std::chrono::milliseconds(static_cast<long>(config.camera.grab_timeout_s * 1000.0));
    CaptureStep step = CaptureStep::LightsOn;
    int stop = 0;
    // The step's text, as the log, the API and a failure reason give it.
    const auto text = [&] {
        switch (step) {
        case CaptureStep::Move:
        case CaptureStep::Settle:
        case CaptureStep::Grab:
            return "stop " + std::to_string(stop) + " (" + mm_text(r.stop_mm(stop)) + "): " + to_string(step);
        case CaptureStep::Park:
            return "park (" + mm_text(r.park_mm) + ")";
        default:
            return std::string(to_string(step));
        }
    };
    std::optional<drivers::LightsOn> lights; // off again on every way out of this function
    bool aborted = false;
    // The park move; what went wrong, or empty. On failure the rail is stopped.
    const auto park = [&]() -> std::string {
        try {
            rail.move_to(r.park_mm);
            return {};
        } catch (const std::exception& e) {
            rail.stop();
            return e.what();
        }
    };
    try {
        while (step != CaptureStep::Done) {
            if (hooks.progress)
                hooks.progress(text());
            // The last frame is taken: a stop request no longer aborts.
            if (step < CaptureStep::Park && hooks.abort_reason)
                if (std::string why = hooks.abort_reason(); !why.empty())
                    throw Aborted{why};
            switch (step) {
            case CaptureStep::LightsOn:
                lights.emplace(light, config.light.warmup_s);
                step = r.home_each_scan ? CaptureStep::Home : CaptureStep::Move;
                break;
            case CaptureStep::Home:
                rail.home();
                step = CaptureStep::Move;
                break;
            case CaptureStep::Move:
                rail.move_to(r.stop_mm(stop));
                step = CaptureStep::Settle;
                break;
            case CaptureStep::Settle:
                std::this_thread::sleep_for(std::chrono::duration<double>(r.settle_s));
                step = CaptureStep::Grab;
                break;
            case CaptureStep::Grab: {
                CapturedFrame f;
                f.frame = camera.grab(r.stop_mm(stop), timeout);
                f.rail_mm = r.stop_mm(stop);
                out.frames.push_back(std::move(f));
                storage::crash_point("capture.frame");
                step = ++stop < r.stops ? CaptureStep::Move : CaptureStep::Park;
                break;
            }
            case CaptureStep::Park:
                // A failed park keeps the frames: the scan is partial.
                if (const std::string why = park(); !why.empty()) {
                    out.status = "partial";
                    out.reason = text() + ": " + why;
                }
                step = CaptureStep::LightsOff;
                break;
            case CaptureStep::LightsOff:
                lights.reset();
                step = CaptureStep::Done;
                break;
            case CaptureStep::Done:
                break;
            }
        }
    } catch (const Aborted& a) {
        aborted = true;
        out.status = "failed";
        out.reason = text() + ": aborted: " + a.reason;
    } catch (const std::exception& e) {
        out.status = "failed";
        out.reason = text() + ": " + e.what();
    }
    if (out.status == "failed") {
        if (aborted && hooks.may_park && hooks.may_park()) {
            const std::string why = park();
            out.reason += why.empty() ? "; parked" : "; not parked: " + why;
        } else {
            rail.stop(); // feed hold and reset: nothing queued runs on
        }
        lights.reset();
    }
    out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return out;
}

} // namespace capwatch::app
