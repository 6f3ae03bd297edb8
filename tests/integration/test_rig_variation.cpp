// The stitcher on simulated rigs that are not what they report: tilted,
// drifting, with a long rail or a biased depth. Each variation is checked
// with the rig solve on (it must find the variation and keep the mosaic
// true) and off (the same figure must fail, so the test proves the solve).
// Seeds 301-306 and 308-310 are the tests' own: not the generalisation suite's held-out
// seeds, and not the ones the solve was tuned on.
//
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/tools/stitch_check.h"

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>

using namespace capwatch;

namespace {

struct Result {
    pipeline::RigSolve rig;
    cv::Point2d mean_cap_offset_mm;  // mosaic - truth, over caps seen whole
    double median_cap_error_mm = 0;
    double worst_position_error_mm = 0; // solved camera position against the truth, over the stops
    double casing_height_share = 0;
};

Result stitch_rig(const app::Config& config, bool self_calibrate, const pipeline::RigSolve* previous = nullptr) {
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const app::SimulatedScan scan = sim.scan(1, 30.0, 0);
    const auto info = app::capture_info(config, "");
    const pipeline::PinholeCamera camera = app::to_pipeline(info.camera);
    std::vector<pipeline::Frame> frames;
    for (const auto& f : scan.frames)
        frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
    pipeline::StitchConfig cfg = app::to_pipeline(config.stitch);
    cfg.self_calibrate = self_calibrate;
    const pipeline::Mosaic m = pipeline::stitch(frames, camera, app::to_pipeline(info.bed), cfg, previous);
    const app::StitchAccuracy acc = app::check_stitch(sim.model(), scan, m, camera);
    Result r;
    r.rig = m.rig;
    for (const auto& o : acc.cap_centre_offset_mm)
        r.mean_cap_offset_mm += o / static_cast<double>(acc.cap_centre_offset_mm.size());
    std::vector<double> e = acc.cap_centre_error_mm;
    std::sort(e.begin(), e.end());
    r.median_cap_error_mm = e.empty() ? 1e9 : e[e.size() / 2];
    for (size_t i = 0; i < scan.frames.size(); ++i)
        r.worst_position_error_mm =
            std::max(r.worst_position_error_mm, cv::norm(m.camera_mm[i] - scan.frames[i].true_position_mm));
    r.casing_height_share = acc.casing_height_share();
    UNSCOPED_INFO("rig solve " << (self_calibrate ? "on" : "off") << ": roll " << m.rig.roll_deg << " pitch "
                  << m.rig.pitch_deg << " depth scale " << m.rig.depth_scale << " height " << m.rig.height_mm
                  << " rail scale " << m.rig.rail_scale << " drift " << m.rig.drift_mm_per_m << " mm/m; mean cap offset "
                  << r.mean_cap_offset_mm << " mm, median cap error " << r.median_cap_error_mm
                  << " mm, worst stop " << r.worst_position_error_mm << " mm, casing within 3 mm "
                  << r.casing_height_share);
    return r;
}

app::Config rig_config(long long seed) {
    app::Config config = app::default_config();
    config.simulator.seed = seed;
    return config;
}

} // namespace

TEST_CASE("A rolled and pitched camera: the solve finds the tilt and the mosaic stays on the bed",
          "[sim][slow][rig]") {
    app::Config config = rig_config(301);
    config.simulator.rig.roll_deg = 1.0;
    config.simulator.rig.pitch_deg = -0.8;
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    CHECK(on.rig.roll_deg == Approx(1.0).margin(0.08));
    CHECK(on.rig.pitch_deg == Approx(-0.8).margin(0.08));
    // 0.19 mm; 0.56 while the strip over the gap between bins was matched
    // on the sliver of casing it holds (the step there 0.16 mm short).
    CHECK(cv::norm(on.mean_cap_offset_mm) < 0.4);
    CHECK(on.median_cap_error_mm < 1.2);
    // Taken as looking straight down, a 1 deg roll moves the whole bed
    // 13 mm across and the pitch 10 mm along.
    const Result off = stitch_rig(config, false);
    CHECK_FALSE(off.rig.solved);
    CHECK(cv::norm(off.mean_cap_offset_mm) > 8.0);
}

TEST_CASE("A drifting carriage: the solve follows it to the far end", "[sim][slow][rig]") {
    app::Config config = rig_config(302);
    config.simulator.rig.drift_mm_per_m = 5.0;
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    CHECK(on.rig.drift_mm_per_m == Approx(5.0).margin(0.7));
    CHECK(on.worst_position_error_mm < 1.2);
    // Anchored on the reported positions, the far stops are pulled back
    // by most of the 4.8 mm.
    const Result off = stitch_rig(config, false);
    CHECK(off.worst_position_error_mm > 2.5);
}

TEST_CASE("A yawed camera: the solve reads the yaw off the rims and the mosaic is not turned",
          "[sim][slow][rig]") {
    app::Config config = rig_config(309);
    config.simulator.rig.yaw_deg = 0.5;
    config.simulator.rig.drift_mm_per_m = 2.0;
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    CHECK(on.rig.yaw_deg == Approx(0.5).margin(0.03));
    CHECK(on.rig.rim_lines >= 8);
    // Its standard error is reported, and the truth lies within it.
    CHECK(on.rig.yaw_sd_deg > 0.0);
    CHECK(std::abs(on.rig.yaw_deg - 0.5) < 4.0 * on.rig.yaw_sd_deg);
    // The drift is told apart from the yaw: 0.5 deg alone would read as 8.7 mm/m.
    CHECK(on.rig.drift_mm_per_m == Approx(2.0).margin(1.5));
    // Slanted by the yaw, the rims' edges fall at every phase of a pixel:
    // the width is read to tenths of a millimetre, and its error says so.
    CHECK(on.rig.bin_width_mm == Approx(571.5).margin(0.3));
    CHECK(on.rig.bin_width_sd_mm < 0.25);
    CHECK(std::abs(on.rig.bin_width_mm - 571.5) < 4.0 * on.rig.bin_width_sd_mm);
    CHECK(on.worst_position_error_mm < 1.2);
    CHECK(on.median_cap_error_mm < 1.2);
    // Without the yaw the stops run off on the drift's line, and the bed is
    // turned 0.5 deg: the far caps are 4-8 mm out.
    config.stitch.solve_yaw = false;
    const Result off = stitch_rig(config, true);
    CHECK(off.rig.yaw_deg == 0.0);
    CHECK(off.worst_position_error_mm > 4.0);
}

TEST_CASE("A rail 0.4 % long: with its scale solved the far end follows", "[sim][slow][rig]") {
    app::Config config = rig_config(305);
    config.simulator.rig.rail_scale_error = 0.004;
    REQUIRE(config.stitch.solve_rail_scale); // the default
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    CHECK(on.rig.rail_scale == Approx(1.004).margin(0.001));
    CHECK(on.rig.rail_scale_read == on.rig.rail_scale);
    CHECK(on.worst_position_error_mm < 1.0);
    // The scale is carried, as the drift is: given a previous scan that read
    // it right, this scan's reading leans on that one (one scan alone reads
    // it to ~0.04 %). Not carried, it would read as alone.
    pipeline::RigSolve previous = on.rig;
    previous.rail_scale_read = 1.004;
    const Result carried = stitch_rig(config, true, &previous);
    CHECK(std::abs(carried.rig.rail_scale_read - 1.004) < 0.5 * std::abs(on.rig.rail_scale_read - 1.004) + 1e-5);
    CHECK(carried.rig.rail_scale == carried.rig.rail_scale_read);
    // Anchored on the reported positions, the far stop is 3.8 mm short of
    // the truth (the anchored solve leaves 3 mm of it).
    config.stitch.solve_rail_scale = false;
    const Result anchored = stitch_rig(config, true);
    CHECK(anchored.rig.rail_scale == 1.0);
    CHECK(anchored.worst_position_error_mm > 2.5);
}

TEST_CASE("A depth that reads 1 % long: the solve rescales it and the casing sits at height 0",
          "[sim][slow][rig]") {
    app::Config config = rig_config(303);
    config.simulator.rig.depth_scale_error = 0.01;
    config.simulator.rig.depth_offset_mm = 1.5;
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    // 1 % and 1.5 mm at 749 mm read as a 1.2 % scale.
    CHECK(on.rig.depth_scale == Approx(1.012).margin(0.002));
    CHECK(on.rig.height_mm == Approx(749.0).margin(1.5));
    // The rig as reported reads 86-88 % here (casing beside caps is filled).
    CHECK(on.casing_height_share > 0.8);
    CHECK(on.median_cap_error_mm < 1.2);
    // Unsolved, the casing reads 9 mm deep: almost no casing height is within 3 mm.
    const Result off = stitch_rig(config, false);
    CHECK(off.casing_height_share < 0.2);
}

TEST_CASE("A rig as reported: the solve finds nothing to correct", "[sim][slow][rig]") {
    app::Config config = rig_config(304);
    config.simulator.rig.drift_mm_per_m = 0.0;
    const Result on = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    CHECK(std::abs(on.rig.roll_deg) < 0.05);
    CHECK(std::abs(on.rig.pitch_deg) < 0.05);
    CHECK(on.rig.depth_scale == Approx(1.0).margin(0.002));
    CHECK(on.rig.rail_scale == 1.0); // solved, but within the steps' own bias: the reported rail is kept
    CHECK(std::abs(on.rig.drift_mm_per_m) < 0.7);
    CHECK(on.rig.plane_rms_mm < 2.0);
    CHECK(on.rig.step_rms_mm < 0.1);
    CHECK(on.worst_position_error_mm < 1.0);
    // Rims square to the rows in every frame. The simulator's pixels
    // integrate their area across an edge, so the width is read to a tenth
    // of a pixel (point-sampled, it was off by up to one: 571.8 on seed
    // 102). All its edges fall at one phase of a pixel, so its standard
    // error still allows for an image that places them only to the pixel.
    CHECK(on.rig.bin_width_mm == Approx(571.5).margin(0.1 * (749.0 - 40.0) / 693.0));
    CHECK(on.rig.bin_width_sd_mm > 0.2);
    // A width read (or set) 0.35 % off moves the solved height ~0.2 %, and
    // the steps with it. Whether the rail is off is judged on the steps at
    // the reported height: this rail as reported stays as reported.
    config.stitch.bin_width_mm = 569.5;
    const Result misled = stitch_rig(config, true);
    REQUIRE(misled.rig.solved);
    CHECK(misled.rig.height_mm < on.rig.height_mm - 0.5);
    CHECK(misled.rig.rail_scale == 1.0);
    CHECK(misled.worst_position_error_mm < 1.0);
}


// The depth, the reported height and the rail cannot tell a bigger world
// from a nearer one: with all three off, the solve splits the scale by
// their sigmas, and the height (the tightest) keeps most of its error. The
// bins' width, known at install, is the length that breaks the tie.
TEST_CASE("Scale off three ways (height and depth and rail): the bins' known width pins it", "[sim][slow][rig]") {
    app::Config config = rig_config(310);
    // The camera 1.5 mm lower than reported: at the reported height the
    // world reads 0.2 % large, and the rail 0.3 % long reads 0.5 %.
    config.simulator.rig.height_error_mm = -1.5;
    config.simulator.rig.rail_scale_error = 0.003;
    config.simulator.rig.depth_scale_error = 0.005;
    config.simulator.rig.yaw_deg = 0.3;
    config.simulator.rig.pitch_deg = 0.5;
    config.stitch.bin_width_mm = 571.5; // the simulator's bins, as sim.yaml has them
    const double true_height = config.camera.height_mm - 1.5;
    const Result on = stitch_rig(config, true);
    config.stitch.bin_width_mm = 0.0;
    const Result off = stitch_rig(config, true);
    REQUIRE(on.rig.solved);
    REQUIRE(off.rig.solved);
    // Unknown, the height stays near the reported one (measured 0.94 mm
    // high at height_sigma_mm 2) and the rail is followed at what the steps
    // read there (0.36 % long): the far stops are 0.65 mm long.
    CHECK(std::abs(off.rig.height_mm - true_height) > 0.8);
    CHECK(off.rig.rail_scale > 1.0035);
    CHECK(off.worst_position_error_mm > 0.5);
    // Known to 0.5 mm, the width weighs about nine times the height's
    // 2 mm: the height is solved to 0.16 mm. The rail is then read at what
    // this one scan's chain of matched steps says, 0.345 % long: a chain of
    // 16 steps reads a rail to ~0.04 % (the steps' own scatter), which sets
    // the far stops here (0.38 mm), not the scale. Over scans the carried
    // rail averages that out; the scale error would not.
    CHECK(on.rig.bin_width_mm == Approx(571.5).margin(0.6));
    CHECK(on.rig.bin_width_sd_mm > 0.0);
    CHECK(std::abs(on.rig.height_mm - true_height) < 0.3);
    CHECK(std::abs(on.rig.height_mm - true_height) < 0.5 * std::abs(off.rig.height_mm - true_height));
    CHECK(std::abs(on.rig.rail_scale - 1.003) < 0.0006);
    CHECK(on.worst_position_error_mm < off.worst_position_error_mm - 0.2);
}

// The measurement the rail's scale and the drift are solved from: each
// matched step against the true step. Strips matched on everything in
// them read the steps 0.1-0.2 % off (a cap's highlight and sides move with
// the camera, fattened depth lands toward each nadir) and a strip over a
// rim 0.6-0.8 mm long; matched on the casing they are right to hundredths.
TEST_CASE("Matched steps are the true steps, to hundredths of a millimetre", "[sim][slow][rig]") {
    app::Config config = rig_config(308);
    config.simulator.rig.drift_mm_per_m = 3.0;
    auto scenario = app::scenario_of(config.simulator);
    scenario.rail_sigma_mm = 0.0; // every error left is the matcher's
    const app::ScanSimulator sim(config, scenario);
    const app::SimulatedScan scan = sim.scan(1, 30.0, 0);
    const auto info = app::capture_info(config, "");
    const pipeline::PinholeCamera camera = app::to_pipeline(info.camera);
    std::vector<pipeline::Frame> frames;
    for (const auto& f : scan.frames)
        frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
    const auto step_errors = [&](const pipeline::StitchConfig& cfg) {
        const pipeline::Mosaic m = pipeline::stitch(frames, camera, app::to_pipeline(info.bed), cfg);
        std::vector<cv::Point2d> e;
        for (size_t i = 0; i + 1 < scan.frames.size(); ++i) {
            const cv::Point2d truth = scan.frames[i + 1].true_position_mm - scan.frames[i].true_position_mm;
            const cv::Point2d step(m.pairs[i].offset_px.x * camera.height_mm / camera.fx,
                                   m.pairs[i].offset_px.y * camera.height_mm / camera.fy);
            e.push_back(step - truth);
        }
        return e;
    };
    pipeline::StitchConfig cfg = app::to_pipeline(config.stitch);
    cfg.self_calibrate = false; // the steps as matched, in the reported rig's millimetres
    const std::vector<cv::Point2d> e = step_errors(cfg);
    cv::Point2d mean;
    double worst = 0;
    for (const auto& d : e) {
        mean += d / static_cast<double>(e.size());
        worst = std::max(worst, cv::norm(d));
    }
    INFO("mean step error " << mean << " mm, worst " << worst << " mm over " << e.size() << " steps");
    // 0.03 mm a 60 mm step: 0.05 %, 0.5 mm over the rail.
    CHECK(std::abs(mean.y) < 0.03);
    CHECK(std::abs(mean.x) < 0.03);
    CHECK(worst < 0.2);
}

// A step far from the others is either a false peak (stereo depth over the
// gap between bins) or the carriage really slipping. The frames' edge
// strips tell them apart: here the carriage slips 1.4 mm past the reported
// stop 9, and stays 1.4 mm ahead. The stray step must stand (a rule that
// leaves stray steps out puts stops 9-16 1.4 mm off).
TEST_CASE("A carriage that slips: the stray step is confirmed and followed", "[sim][slow][rig]") {
    app::Config config = rig_config(306);
    config.simulator.rig.drift_mm_per_m = 0.0;
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const app::SimulatedScan scan = sim.scan(1, 30.0, 0);
    const auto info = app::capture_info(config, "");
    const pipeline::PinholeCamera camera = app::to_pipeline(info.camera);
    constexpr size_t kSlipAt = 9;
    constexpr double kSlipMm = 1.4;
    std::vector<pipeline::Frame> frames;
    for (size_t i = 0; i < scan.frames.size(); ++i) {
        const auto& f = scan.frames[i];
        frames.push_back({f.image.rgb, f.image.depth, f.rail_mm - (i >= kSlipAt ? kSlipMm : 0.0)});
    }
    const pipeline::Mosaic m =
        pipeline::stitch(frames, camera, app::to_pipeline(info.bed), app::to_pipeline(config.stitch));
    REQUIRE(m.rig.solved);
    REQUIRE(m.pairs.size() == scan.frames.size() - 1);
    const pipeline::PairOffset& slip = m.pairs[kSlipAt - 1];
    CHECK_FALSE(slip.fell_back);
    CHECK_FALSE(slip.left_out);
    CHECK_FALSE(slip.second_opinion);
    // The matched step carries the slip: 1.4 mm over the reported 60.
    CHECK(slip.offset_px.y - slip.predicted_px.y > 0.8 * kSlipMm * camera.fy / camera.height_mm);
    double worst = 0;
    for (size_t i = 0; i < scan.frames.size(); ++i)
        worst = std::max(worst, cv::norm(m.camera_mm[i] - scan.frames[i].true_position_mm));
    INFO("worst stop " << worst << " mm, rail scale " << m.rig.rail_scale);
    CHECK(worst < 1.0);
}
