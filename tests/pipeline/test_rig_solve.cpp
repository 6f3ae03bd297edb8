// The rig solve's parts on exact data: the casing plane of a tilted camera,
// and positions on a line whose slope is free.
#include "capwatch/pipeline/stitch.h"

#include "plane_frames.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch;
using namespace capwatch::pipeline;

namespace {

// Depth frames of a flat casing `distance_mm` below a camera tilted by
// `tilt` (camera from nadir), with a few caps standing on it.
std::vector<Frame> tilted_plane_frames(const PinholeCamera& cam, const cv::Matx33d& tilt, double distance_mm,
                                       int count, int cap_every = 4, double cap_mm = 30.0) {
    std::vector<Frame> frames;
    for (int i = 0; i < count; ++i) {
        Frame f;
        f.rail_mm = 60.0 * i;
        f.rgb = cv::Mat(cam.height, cam.width, CV_8UC3, cv::Scalar::all(90));
        f.depth.create(cam.height, cam.width, CV_16UC1);
        for (int v = 0; v < cam.height; ++v)
            for (int u = 0; u < cam.width; ++u) {
                const cv::Vec3d ray = tilt.t() * cv::Vec3d((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
                double z = distance_mm / ray[2]; // where the ray meets the plane
                // Caps (30 mm tall, a quarter of the view by default): nearer,
                // and off the plane. cap_every < 0: all but one cell in -cap_every.
                const int cell = u / 25 + v / 25 + i;
                if (cap_every > 0 ? cell % cap_every == 0 : cell % -cap_every != 0)
                    z -= cap_mm;
                f.depth.at<uint16_t>(v, u) = static_cast<uint16_t>(std::lround(z / cam.depth_unit_mm));
            }
        frames.push_back(std::move(f));
    }
    return frames;
}

} // namespace

TEST_CASE("The casing plane gives a tilted camera's roll, pitch and distance", "[pipeline][rig]") {
    const PinholeCamera cam = testing::small_camera();
    const cv::Rect band(0, 0, cam.width, cam.height);
    const StitchConfig cfg;
    for (const auto& [roll, pitch] : {std::pair{0.0, 0.0}, {1.0, -0.8}, {-0.6, 1.0}}) {
        const cv::Matx33d tilt = rig_tilt(roll, pitch);
        const CasingPlane plane = fit_casing_plane(tilted_plane_frames(cam, tilt, 752.0, 3), band, cam, cfg);
        REQUIRE(plane.ok);
        // The normal is the tilt's third column; the caps (a quarter of the
        // view, 30 mm up) are not part of the plane.
        const cv::Vec3d expected(tilt(0, 2), tilt(1, 2), tilt(2, 2));
        CHECK(cv::norm(plane.normal - expected) < 2e-4);
        CHECK(plane.distance_mm == Approx(752.0).margin(0.1));
        CHECK(plane.rms_mm < 0.1);
    }
}

TEST_CASE("Opened caps over most of the view are not taken for the casing", "[pipeline][rig]") {
    // Two thirds of the view are flat cap tops 24 mm up (a dense flush at
    // 33 h): the commonest depth, but not the farthest surface.
    const PinholeCamera cam = testing::small_camera();
    const CasingPlane plane = fit_casing_plane(tilted_plane_frames(cam, rig_tilt(0.4, 0.2), 749.0, 6, -3, 24.0),
                                               cv::Rect(0, 0, cam.width, cam.height), cam, StitchConfig{});
    REQUIRE(plane.ok);
    CHECK(plane.distance_mm == Approx(749.0).margin(0.1));
}

TEST_CASE("A scan whose casing plane disagrees with the last scan's carries the last rig", "[pipeline][rig]") {
    const PinholeCamera cam = testing::small_camera();
    const testing::PlaneScan scan = testing::plane_scan(cam, 5, 60.0, [](int) { return cv::Point2d(0, 0); });
    const BedRegion region{-290.0, 290.0, -150.0, 400.0};
    const Mosaic first = stitch(scan.frames, cam, region, testing::small_stitch_config());
    REQUIRE(first.rig.solved);
    CHECK_FALSE(first.rig.carried);
    CHECK(rig_concern(first.rig, nullptr).empty());
    // The same frames with the depth 2 % long: a plane 15 mm farther.
    std::vector<Frame> longer = scan.frames;
    for (Frame& f : longer) {
        f.depth = f.depth.clone();
        f.depth.convertTo(f.depth, CV_16U, 1.02);
    }
    const Mosaic second = stitch(longer, cam, region, testing::small_stitch_config(), &first.rig);
    REQUIRE(second.rig.solved);
    CHECK(second.rig.carried);
    CHECK(second.rig.casing_distance_mm == Approx(first.rig.casing_distance_mm));
    CHECK_THAT(rig_concern(second.rig, &first.rig), Catch::Matchers::Contains("carried"));
    // Without the previous scan, the same frames solve to the longer depth.
    const Mosaic alone = stitch(longer, cam, region, testing::small_stitch_config());
    CHECK_FALSE(alone.rig.carried);
    CHECK(alone.rig.casing_distance_mm == Approx(749.0 * 1.02).margin(0.2));
}

TEST_CASE("The rig gate names what is out of bounds", "[pipeline][rig]") {
    RigSolve ok;
    ok.solved = true;
    ok.plane_rms_mm = 1.4;
    ok.step_rms_mm = 0.05;
    CHECK(rig_concern(ok, nullptr).empty());
    RigSolve slipped = ok;
    slipped.step_rms_mm = 0.9;
    CHECK_THAT(rig_concern(slipped, &ok), Catch::Matchers::Contains("matched steps 0.90 mm"));
    RigSolve knocked = ok;
    knocked.roll_deg = 0.5;
    CHECK_THAT(rig_concern(knocked, &ok), Catch::Matchers::Contains("tilt moved 0.50 deg"));
    CHECK(rig_concern(knocked, nullptr).empty());
    RigSolve unsolved;
    unsolved.note = "too little depth";
    CHECK_THAT(rig_concern(unsolved, &ok), Catch::Matchers::Contains("not solved: too little depth"));
}

TEST_CASE("The casing plane is refused where there is too little depth", "[pipeline][rig][bad-input]") {
    const PinholeCamera cam = testing::small_camera();
    std::vector<Frame> frames = tilted_plane_frames(cam, cv::Matx33d::eye(), 749.0, 2);
    for (Frame& f : frames)
        f.depth.setTo(0);
    const CasingPlane plane = fit_casing_plane(frames, cv::Rect(0, 0, cam.width, cam.height), cam, StitchConfig{});
    CHECK_FALSE(plane.ok);
    CHECK_THAT(plane.note, Catch::Matchers::Contains("too little depth"));
}

TEST_CASE("Positions on a line: the slope follows the steps, not the reported positions", "[pipeline][positions]") {
    // A rail 0.5 % long and a carriage drifting 5 mm a metre: the true
    // positions run off the reported ones steadily.
    std::vector<double> rail, along, across;
    for (int i = 0; i < 17; ++i)
        rail.push_back(60.0 * i);
    for (int i = 0; i + 1 < 17; ++i) {
        along.push_back(60.0 * 1.005);
        across.push_back(60.0 * 0.005);
    }
    const std::vector<uint8_t> all(16, 1), none(16, 0);
    const LineSolve y = solve_positions_on_line(rail, along, all, 0.3, 0.1, 1.0, 0.005);
    CHECK(y.slope == Approx(1.005).margin(2e-4));
    CHECK(y.position_mm.back() == Approx(960.0 * 1.005).margin(0.2));
    CHECK(y.slope_sd < 0.001);
    const LineSolve x = solve_positions_on_line(rail, across, all, 0.3, 0.1, 0.0, 0.01);
    CHECK(x.slope * 1000.0 == Approx(5.0).margin(0.2));
    CHECK(x.position_mm.back() == Approx(4.8).margin(0.2));
    // The old solve anchors every stop on the reported position: the far
    // end is pulled back by most of the drift.
    const std::vector<double> anchored = solve_positions(std::vector<double>(17, 0.0), across, all, 0.3, 0.1);
    CHECK(anchored.back() < 4.8 - 1.5);
    // With no steps, only the priors speak: the slope is its prior.
    const LineSolve prior_only = solve_positions_on_line(rail, along, none, 0.3, 0.1, 1.0, 0.005);
    CHECK(prior_only.slope == Approx(1.0).margin(1e-9));
    CHECK(prior_only.position_mm[8] == Approx(480.0).margin(1e-6));
}
