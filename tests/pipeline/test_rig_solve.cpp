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

namespace {

// Frames of one bin seen from straight above: the floor 300 mm below the
// casing, the side rims' 10 mm tops 40 mm above it, `outer_mm` apart
// outside, their outer edges slanting by `slant_px_per_row`. The image is
// area-sampled across the rims' edges (a real sensor's pixels integrate
// their area) or point-sampled (the simulator's rasterizer).
std::vector<Frame> bin_frames(const PinholeCamera& cam, double outer_mm, double slant_px_per_row, bool area_sampled,
                              int count = 4) {
    constexpr double kCasingMm = 749.0, kRimTopMm = kCasingMm - 40.0, kFloorMm = kCasingMm + 300.0;
    std::vector<Frame> frames;
    for (int i = 0; i < count; ++i) {
        Frame f;
        f.rail_mm = 60.0 * i;
        f.rgb.create(cam.height, cam.width, CV_8UC3);
        f.depth.create(cam.height, cam.width, CV_16UC1);
        const double shift_px = 0.37 * i; // the carriage's drift moves the bin across the frames
        for (int v = 0; v < cam.height; ++v) {
            const double slant = slant_px_per_row * (v - cam.cy) + shift_px;
            const double outer[2] = {cam.cx - 0.5 * outer_mm * cam.fx / kRimTopMm + slant,
                                     cam.cx + 0.5 * outer_mm * cam.fx / kRimTopMm + slant};
            const double rim_px = 10.0 * cam.fx / kRimTopMm;
            for (int u = 0; u < cam.width; ++u) {
                // The share of the pixel [u - 0.5, u + 0.5] on a rim top.
                const auto covered = [&](double a, double b) {
                    if (!area_sampled)
                        return u >= a && u < b ? 1.0 : 0.0;
                    return std::clamp(std::min(b, u + 0.5) - std::max(a, u - 0.5), 0.0, 1.0);
                };
                const double on_rim = covered(outer[0], outer[0] + rim_px) + covered(outer[1] - rim_px, outer[1]);
                const double on_floor = covered(-1e9, outer[0]) + covered(outer[1], 1e9);
                const bool outside = u < outer[0] || u >= outer[1];
                const double lum = 200.0 * on_rim + 50.0 * on_floor + 110.0 * (1.0 - on_rim - on_floor); // casing inside
                f.rgb.at<cv::Vec3b>(v, u) = cv::Vec3b::all(cv::saturate_cast<uint8_t>(lum));
                const double z = on_rim >= 0.5 || (u >= outer[0] && u < outer[0] + rim_px) ||
                                         (u >= outer[1] - rim_px && u < outer[1])
                                     ? kRimTopMm
                                     : outside ? kFloorMm : kCasingMm;
                f.depth.at<uint16_t>(v, u) = static_cast<uint16_t>(std::lround(z / cam.depth_unit_mm));
            }
        }
        frames.push_back(std::move(f));
    }
    return frames;
}

} // namespace

// The one length that pins the rig's scale (stitch.bin_width_mm).
TEST_CASE("The bins' width is read from the rims' edges to a fraction of a pixel", "[pipeline][rig]") {
    const PinholeCamera cam; // the ZED's 1280 x 720 (a rim top is ~10 px wide)
    const double px_mm = 709.0 / cam.fx;
    // Slanting edges fall at every phase of a pixel: read to a tenth of
    // one, and the standard error says so.
    const BinWidthFit slanted = measure_bin_width(bin_frames(cam, 571.5, 0.004, true), cam, 749.0);
    REQUIRE(slanted.ok);
    CHECK(slanted.frames_used == 4);
    CHECK(slanted.width_mm == Approx(571.5).margin(0.1 * px_mm));
    CHECK(slanted.sd_mm < 0.2 * px_mm);
    // Square to the rows and point-sampled, an edge is placed only to the
    // pixel: the width is off by up to one, and the standard error grows to
    // take it in.
    const BinWidthFit square = measure_bin_width(bin_frames(cam, 571.5, 0.0, false), cam, 749.0);
    REQUIRE(square.ok);
    CHECK(square.sd_mm > 0.3 * px_mm);
    CHECK(std::abs(square.width_mm - 571.5) < 1.0 * px_mm);
    CHECK(std::abs(square.width_mm - 571.5) < 3.0 * square.sd_mm);
    // A wider bin reads wider by as much.
    const BinWidthFit wide = measure_bin_width(bin_frames(cam, 600.0, 0.004, true), cam, 749.0);
    REQUIRE(wide.ok);
    CHECK(wide.width_mm - slanted.width_mm == Approx(28.5).margin(0.2 * px_mm));
    // No rims in view: refused, and said why.
    std::vector<Frame> bare = tilted_plane_frames(cam, cv::Matx33d::eye(), 749.0, 4);
    const BinWidthFit none = measure_bin_width(bare, cam, 749.0);
    CHECK_FALSE(none.ok);
    CHECK_THAT(none.note, Catch::Matchers::Contains("too few frames"));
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
    RigSolve misread = ok; // a height 8 mm off, or the wrong bins set
    misread.bin_width_mm = 573.6;
    misread.bin_width_residual_mm = 2.1;
    CHECK_THAT(rig_concern(misread, nullptr), Catch::Matchers::Contains("the bins read 573.6 mm wide, +2.1 mm"));
    misread.bin_width_residual_mm = 0.4;
    CHECK(rig_concern(misread, nullptr).empty());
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
