#include "capwatch/daemon/capture.h"

#include "capwatch/daemon/time_text.h"

#include <chrono>
#include <cstdio>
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

CaptureOutcome capture_scan(drivers::Rail& rail, drivers::Camera& camera, drivers::Light& light,
                            const Config& config, const CaptureHooks& hooks) {
    using Clock = std::chrono::steady_clock;
    const auto t0 = Clock::now();
    CaptureOutcome out;
    const RailConfig& r = config.rail;
    const auto timeout = std::chrono::milliseconds(static_cast<long>(config.camera.grab_timeout_s * 1000.0));
    auto progress = [&](const std::string& step) {
        if (hooks.progress)
            hooks.progress(step);
    };
    auto check_abort = [&] {
        if (hooks.abort_reason)
            if (std::string why = hooks.abort_reason(); !why.empty())
                throw Aborted{why};
    };
    std::string step = "lights on";
    try {
        drivers::LightsOn lights(light, config.light.warmup_s); // off again on every way out of this scope
        progress(step);
        if (r.home_each_scan) {
            step = "home";
            check_abort();
            rail.home();
            progress(step);
        }
        for (int i = 0; i < r.stops; ++i) {
            const double at = r.stop_mm(i);
            step = "stop " + std::to_string(i) + " (" + mm_text(at) + "): move";
            check_abort();
            rail.move_to(at);
            progress(step);
            std::this_thread::sleep_for(std::chrono::duration<double>(r.settle_s));
            step = "stop " + std::to_string(i) + " (" + mm_text(at) + "): grab";
            check_abort();
            CapturedFrame f;
            f.frame = camera.grab(at, timeout);
            f.rail_mm = at;
            f.captured_at = utc_text(std::chrono::duration<double>(f.frame->wall_time.time_since_epoch()).count());
            out.frames.push_back(std::move(f));
            progress(step);
        }
    } catch (const Aborted& a) {
        out.status = "failed";
        out.reason = step + ": aborted: " + a.reason;
    } catch (const std::exception& e) {
        out.status = "failed";
        out.reason = step + ": " + e.what();
    }
    if (out.status == "failed") {
        rail.stop(); // feed hold and reset: nothing queued runs on
        out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
        return out;
    }
    // Park with the lights already off; a failed park keeps the frames.
    try {
        rail.move_to(r.park_mm);
        progress("park");
    } catch (const std::exception& e) {
        rail.stop();
        out.status = "partial";
        out.reason = "park (" + mm_text(r.park_mm) + "): " + e.what();
    }
    out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return out;
}

} // namespace capwatch::app
