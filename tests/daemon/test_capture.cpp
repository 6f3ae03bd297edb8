// The capture half of a scan with the real GRBL driver over a pty against
// the simulated GRBL, through each injected fault: it ends recovered, or
// failed with the reason, the rail stopped and the lights off.
#include "capwatch/daemon/service/capture.h"

#include "grbl_rig.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch;
using namespace capwatch::drivers;
using Catch::Matchers::Contains;

namespace {

// A light that remembers whether it was on at each grab.
struct RecordingLight final : Light {
    bool on = false;
    int switched_on = 0;
    void set(bool v) override {
        switched_on += v && !on;
        on = v;
    }
    bool is_on() const override { return on; }
    std::string describe() const override { return "recording light"; }
};

// A camera that hands out small frames, checks the light was on, and can
// fail from a given grab.
struct FakeCamera final : Camera {
    const RecordingLight& light;
    int fail_from = 0; // 1-based grab that starts failing (0: never)
    int grabs = 0;
    bool dark_grab = false;
    explicit FakeCamera(const RecordingLight& l) : light(l) {}
    void open() override {}
    FramePtr grab(double, std::chrono::milliseconds) override {
        ++grabs;
        dark_grab = dark_grab || !light.on;
        if (fail_from > 0 && grabs >= fail_from)
            throw CameraError(CameraError::Kind::BadFrame, "camera: black frame (light panel off or lens covered?)");
        auto f = std::make_shared<CameraFrame>();
        f->bgr = cv::Mat(18, 32, CV_8UC3, cv::Scalar(100, 120, 140));
        f->depth = cv::Mat(18, 32, CV_16UC1, cv::Scalar(7490));
        f->wall_time = std::chrono::system_clock::now();
        f->frame_id = static_cast<uint64_t>(grabs);
        return f;
    }
    std::string describe() const override { return "fake camera"; }
};

struct Rig {
    GrblSim sim;
    GrblRail rail;
    RecordingLight light;
    FakeCamera camera{light};
    app::Config config;
    explicit Rig(GrblSimFaults faults = {}) : sim(testing::fast_grbl_sim(faults)), rail(make_rail(sim)) {
        config.rail.settle_s = 0.0;
        config.rail.home_each_scan = true;
        config.rail.park_mm = 30.0;
        config.light.warmup_s = 0.0;
        rail.init();
    }
    static GrblRail make_rail(const GrblSim& sim) {
        return GrblRail(testing::pty_opener(sim.slave_path()), testing::fast_rail_options(sim));
    }
    app::CaptureOutcome capture(const app::CaptureHooks& hooks = {}) {
        return app::capture_scan(rail, camera, light, config, hooks);
    }
};

} // namespace

TEST_CASE("capture: 17 stops, each frame at its stop with the light on, then park and lights off", "[capture][pty]") {
    Rig rig;
    std::vector<std::string> steps;
    bool lit_while_parking = false;
    const app::CaptureOutcome out = rig.capture({{}, [&](const std::string& s) {
        steps.push_back(s);
        if (s.rfind("park", 0) == 0)
            lit_while_parking = rig.light.on;
    }, {}});
    INFO(out.reason);
    CHECK(out.status == "ok");
    CHECK(lit_while_parking); // park, then lights off
    REQUIRE(out.frames.size() == 17);
    for (size_t i = 0; i < out.frames.size(); ++i)
        CHECK(out.frames[i].rail_mm == Approx(60.0 * static_cast<double>(i)));
    CHECK_FALSE(rig.camera.dark_grab);
    CHECK_FALSE(rig.light.on);
    CHECK(rig.light.switched_on == 1);
    CHECK(rig.sim.machine_position_mm() == Approx(-30.0)); // parked
    CHECK(rig.sim.homings() == 2);                         // at init and at the scan's start
    // The state machine's steps, each reported as it is entered.
    REQUIRE(steps.size() == 1 + 1 + 3 * 17 + 1 + 1); // lights on, home, move/settle/grab per stop, park, lights off
    CHECK(steps[0] == "lights on");
    CHECK(steps[1] == "home");
    CHECK(steps[2] == "stop 0 (0.0 mm): move");
    CHECK(steps[3] == "stop 0 (0.0 mm): settle");
    CHECK(steps[4] == "stop 0 (0.0 mm): grab");
    CHECK(steps[5] == "stop 1 (60.0 mm): move");
    CHECK(steps[52] == "stop 16 (960.0 mm): grab");
    CHECK(steps[53] == "park (30.0 mm)");
    CHECK(steps.back() == "lights off");
}

TEST_CASE("capture: one alarm mid-scan is recovered and the scan completes", "[capture][pty][fault]") {
    GrblSimFaults f;
    f.alarm_on_move = 6;
    Rig rig(f);
    const app::CaptureOutcome out = rig.capture();
    INFO(out.reason);
    CHECK(out.status == "ok");
    CHECK(out.frames.size() == 17);
    CHECK_FALSE(rig.light.on);
}

TEST_CASE("capture: alarms that persist fail the scan with the stop named, rail stopped, lights off",
          "[capture][pty][fault]") {
    GrblSimFaults f;
    f.alarm_on_move = 4;
    f.alarm_every_move = true;
    Rig rig(f);
    const app::CaptureOutcome out = rig.capture();
    CHECK(out.status == "failed");
    CHECK_THAT(out.reason, Contains("stop 3 (180.0 mm): move") && Contains("ALARM:1"));
    CHECK(out.frames.size() == 3);
    CHECK_FALSE(rig.light.on);
    CHECK(rig.sim.state_name() != "Run");
}

TEST_CASE("capture: power lost mid-move fails the scan as a disconnect, lights off", "[capture][pty][fault]") {
    GrblSimFaults f;
    f.close_on_move = 3;
    Rig rig(f);
    const app::CaptureOutcome out = rig.capture();
    CHECK(out.status == "failed");
    CHECK_THAT(out.reason, Contains("stop 2 (120.0 mm): move"));
    CHECK_FALSE(rig.light.on);
}

TEST_CASE("capture: a camera that stops giving frames fails the scan at its stop, rail stopped", "[capture][pty][fault]") {
    Rig rig;
    rig.camera.fail_from = 5;
    const app::CaptureOutcome out = rig.capture();
    CHECK(out.status == "failed");
    CHECK_THAT(out.reason, Contains("stop 4 (240.0 mm): grab") && Contains("black frame"));
    CHECK(out.frames.size() == 4);
    CHECK_FALSE(rig.light.on);
    CHECK(rig.sim.state_name() != "Run");
}

TEST_CASE("capture: an open door aborts the scan before the next step", "[capture][pty][fault]") {
    Rig rig;
    // The door opens once the third frame is in.
    const app::CaptureOutcome out = rig.capture(
        {[&]() -> std::string { return rig.camera.grabs >= 3 ? "door open (gpiochip0 line 12)" : ""; }, {}, {}});
    CHECK(out.status == "failed");
    CHECK_THAT(out.reason, Contains("stop 3 (180.0 mm): move: aborted: door open"));
    CHECK(out.frames.size() == 3);
    CHECK_FALSE(rig.light.on);
}

TEST_CASE("capture: a stop request parks the rail after the step it interrupts, a door never moves it", "[capture][pty][fault]") {
    SECTION("the daemon stopping: parked, lights off") {
        Rig rig;
        const app::CaptureOutcome out = rig.capture(
            {[&]() -> std::string { return rig.camera.grabs >= 5 ? "the daemon is stopping" : ""; }, {},
             [] { return true; }});
        CHECK(out.status == "failed");
        CHECK_THAT(out.reason, Contains("stop 5 (300.0 mm): move: aborted: the daemon is stopping; parked"));
        CHECK(rig.sim.machine_position_mm() == Approx(-30.0)); // at park_mm
        CHECK_FALSE(rig.light.on);
    }
    SECTION("a door open: the rail stays where the last frame was taken") {
        Rig rig;
        const app::CaptureOutcome out = rig.capture(
            {[&]() -> std::string { return rig.camera.grabs >= 5 ? "door open (gpiochip0 line 12)" : ""; }, {},
             [] { return false; }});
        CHECK(out.status == "failed");
        CHECK_THAT(out.reason, !Contains("parked"));
        CHECK(rig.sim.machine_position_mm() == Approx(-240.0)); // stop 4
        CHECK_FALSE(rig.light.on);
    }
}

TEST_CASE("capture: a failed park keeps the frames as a partial scan", "[capture][pty][fault]") {
    GrblSimFaults f;
    f.alarm_on_move = 18; // the park move, and the retry after recovery
    f.alarm_every_move = true;
    Rig rig(f);
    const app::CaptureOutcome out = rig.capture();
    CHECK(out.status == "partial");
    CHECK_THAT(out.reason, Contains("park (30.0 mm)"));
    CHECK(out.frames.size() == 17);
    CHECK_FALSE(rig.light.on);
}
