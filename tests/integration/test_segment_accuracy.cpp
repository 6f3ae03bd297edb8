// Segmentation accuracy on the simulated bed, scored as `capwatch eval`
// scores it, on seeds the code was not tuned on (tuning used seed 11). The
// issue's targets are asserted as stated.
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/sim_scan.h"

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <map>

using namespace capwatch;

namespace {

// The truth and export records of a scan's matches (IoU >= 0.5, as `capwatch eval` matches).
using Matched = std::vector<std::pair<const storage::GtMushroom*, const storage::ExportMushroom*>>;

Matched records_of(const storage::GroundTruth& truth, const storage::ScanExport& exported, const app::ScanScore& s) {
    std::map<int, const storage::GtMushroom*> gt;
    for (const auto& m : truth.mushrooms)
        gt[m.id] = &m;
    std::map<int, const storage::ExportMushroom*> found;
    for (const auto& m : exported.mushrooms)
        found[m.id] = &m;
    Matched out;
    for (const auto& [g, e] : s.matches)
        out.emplace_back(gt.at(g), found.at(e));
    return out;
}

struct Scored {
    app::EvalSummary ours, paper;
    // Diameter error of our matched caps by distance from the rail's axis.
    std::vector<double> near_axis_error_mm, off_axis_error_mm;
    size_t caps = 0;
};

Scored score(const char* scenario, long long seed, std::vector<double> times_h) {
    app::Config config = app::default_config();
    config.simulator.scenario = scenario;
    config.simulator.seed = seed;
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const auto info = app::capture_info(config, "");
    Scored out;
    int k = 0;
    for (const double t : times_h) {
        const app::SimulatedScan scan = sim.scan(++k, t, 0);
        std::vector<pipeline::Frame> frames;
        for (const auto& f : scan.frames)
            frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
        const storage::GroundTruth truth = sim.ground_truth(scan, std::nan(""));
        storage::ScanInfo si;
        si.scan_id = storage::scan_id_of(k);
        si.started_at = "2025-03-18T08:00:00Z";
        for (const char* method : {"watershed", "rd-guidenet"}) {
            app::Config c = config;
            c.segment.method = method;
            const app::ProcessedScan p =
                app::process_scan(si, frames, app::to_pipeline(info.camera), app::to_pipeline(info.bed), c, 0.0);
            app::ScanScore s = app::score_scan(truth, p.exported);
            if (std::string(method) == "watershed") {
                out.caps += p.exported.mushrooms.size();
                for (const auto& [g, e] : records_of(truth, p.exported, s)) {
                    const double err = g->cap_diameter_mm - e->cap_diameter_mm;
                    (std::abs(g->x_mm) > 180 ? out.off_axis_error_mm : out.near_axis_error_mm).push_back(err);
                }
                out.ours.add(std::move(s));
            } else {
                out.paper.add(std::move(s));
            }
        }
    }
    return out;
}

// One simulated scan of `config`'s bed at `hour`, ready for process_scan().
struct OneScan {
    storage::CaptureInfo info;
    std::vector<pipeline::Frame> frames;
    storage::GroundTruth truth;
    storage::ScanInfo si;

    app::ProcessedScan process(const app::Config& config) const {
        return app::process_scan(si, frames, app::to_pipeline(info.camera), app::to_pipeline(info.bed), config, 0.0);
    }

    // Points into `p`.
    Matched matched(const app::ProcessedScan& p) const {
        return records_of(truth, p.exported, app::score_scan(truth, p.exported));
    }
};

OneScan one_scan(const app::Config& config, double hour) {
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    OneScan o;
    o.info = app::capture_info(config, "");
    const app::SimulatedScan scan = sim.scan(1, hour, 0);
    for (const auto& f : scan.frames)
        o.frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
    o.truth = sim.ground_truth(scan, std::nan(""));
    o.si.scan_id = "000001";
    o.si.started_at = "2025-03-18T08:00:00Z";
    return o;
}

// Mean signed x error (export - truth) of matched caps beyond 180 mm on
// each side of the rail's axis, one scan of `seed` with `depth` (the
// simulator's engine), for each far-side share in `shares`.
struct SideBias {
    double minus_x_mm = 0, plus_x_mm = 0;
    size_t minus_caps = 0, plus_caps = 0;
};

std::vector<SideBias> side_bias(long long seed, const std::string& depth, const std::vector<double>& shares) {
    app::Config config = app::default_config();
    config.simulator.seed = seed;
    config.simulator.depth = depth;
    const OneScan scan = one_scan(config, 32.0);
    std::vector<SideBias> out;
    for (const double share : shares) {
        // Either engine's share: the config's own would be this depth's.
        config.segment.far_side_loss_share_stereo = config.segment.far_side_loss_share_synthetic = share;
        const app::ProcessedScan p = scan.process(config);
        SideBias b;
        for (const auto& [g, e] : scan.matched(p)) {
            const double x = g->x_mm, err = e->x_mm - x;
            if (x < -180) {
                b.minus_x_mm += err;
                ++b.minus_caps;
            } else if (x > 180) {
                b.plus_x_mm += err;
                ++b.plus_caps;
            }
        }
        b.minus_x_mm /= static_cast<double>(std::max<size_t>(1, b.minus_caps));
        b.plus_x_mm /= static_cast<double>(std::max<size_t>(1, b.plus_caps));
        UNSCOPED_INFO(depth << " depth, far_side_loss_share " << share << ": mean x error " << b.minus_x_mm
                      << " mm (" << b.minus_caps << " caps) beyond -180 mm, " << b.plus_x_mm << " mm ("
                      << b.plus_caps << " caps) beyond +180 mm");
        out.push_back(b);
    }
    return out;
}

// Mean y error (export - truth) of matched caps, with correct_shading() on or off.
struct Lean {
    double y_mm = 0;
    size_t caps = 0;
    pipeline::ShadingShift shading;
    std::string stitch_report;
};

std::vector<Lean> y_lean(long long seed, const std::vector<double>& max_shifts_mm) {
    app::Config config = app::default_config();
    config.simulator.seed = seed;
    const OneScan scan = one_scan(config, 31.0);
    std::vector<Lean> out;
    for (const double max_shift : max_shifts_mm) {
        config.segment.shading_max_shift_mm = max_shift;
        const app::ProcessedScan p = scan.process(config);
        Lean l;
        for (const auto& [g, e] : scan.matched(p)) {
            l.y_mm += e->y_mm - g->y_mm;
            ++l.caps;
        }
        l.y_mm /= static_cast<double>(std::max<size_t>(1, l.caps));
        l.shading = p.shading;
        l.stitch_report = p.exported.stitch_report;
        UNSCOPED_INFO("shading_max_shift_mm " << max_shift << ": mean y error " << l.y_mm << " mm over " << l.caps
                      << " caps; measured " << p.shading.y_mm << " mm on " << p.shading.caps << " caps"
                      << (p.shading.applied ? ", applied" : ""));
        out.push_back(l);
    }
    return out;
}

double mean(const std::vector<double>& v) {
    double s = 0;
    for (const double e : v)
        s += e;
    return v.empty() ? 0.0 : s / static_cast<double>(v.size());
}

void check_targets(const app::EvalSummary& a) {
    CHECK(a.at50.f1() >= 0.96);
    CHECK(a.at70.f1() >= 0.94);
    CHECK(a.pixels.f1() >= 0.95);
    CHECK(a.pixels.precision() >= 0.97);
    CHECK(app::EvalSummary::mae(a.diameter_error_mm) <= 1.5);
    CHECK(app::EvalSummary::mae(a.centroid_error_mm) <= 1.5);
    CHECK(app::EvalSummary::mae(a.height_error_mm) <= 2.0);
}

} // namespace

TEST_CASE("Default bed: detection, pixels and measurements meet the targets", "[sim][segment-accuracy]") {
    const Scored r = score("default", 2024, {31.0, 39.0});
    REQUIRE(r.ours.gt_caps > 300);
    check_targets(r.ours);
    // No cap reported on the rims, walls or floor: every false positive
    // would be one, and there are none to spare.
    CHECK(r.ours.at50.fp <= 2);
    // The paper's method, measured the same way, stays below ours.
    CHECK(r.paper.at50.f1() < r.ours.at50.f1());
    CHECK(r.paper.pixels.f1() < r.ours.pixels.f1());
    CHECK(r.paper.at50.f1() > 0.8); // but it works: a broken baseline proves nothing
}

TEST_CASE("Sizes are true sizes: no parallax growth off the rail's axis", "[sim][segment-accuracy]") {
    // Seen through a frame's perspective, a 30 mm tall cap 250 mm off-axis
    // would appear ~10 mm displaced and its side would add to its width.
    // On the orthographic mosaic a pixel is mm_per_px of bed wherever it
    // lies, so the diameter error is the same near and far from the axis.
    const Scored r = score("default", 77, {40.0});
    REQUIRE(r.near_axis_error_mm.size() > 40);
    REQUIRE(r.off_axis_error_mm.size() > 20);
    CHECK(std::abs(mean(r.near_axis_error_mm)) < 0.6);
    CHECK(std::abs(mean(r.off_axis_error_mm)) < 0.6);
    CHECK(std::abs(mean(r.off_axis_error_mm) - mean(r.near_axis_error_mm)) < 0.6);
}

TEST_CASE("Caps at the bed's sides sit where they grow: the band the stereo misses is made up",
          "[sim][segment-accuracy]") {
    // Every frame sees a cap 250 mm off the axis from the axis's side, and
    // the flank past the second camera's silhouette has no depth: the mask
    // stops short on the far side and the cap reads ~0.5 mm toward the axis
    // on both sides of the bed. Seed 310 is the tests' own.
    const std::vector<SideBias> b = side_bias(310, "synthetic", {app::default_config().segment.far_side_loss_share_synthetic, 0.0});
    const SideBias& fixed = b[0];
    REQUIRE(fixed.minus_caps > 20);
    REQUIRE(fixed.plus_caps > 20);
    // What is left in common is the stitch's offset for this scan (seeds
    // 101-103 and 310-311 at 30-34 h: -0.3 to +0.3 mm); between the sides,
    // the correction's own error (-0.28 to +0.04 mm, 44-50 caps a side here).
    CHECK(std::abs(fixed.minus_x_mm) < 0.5);
    CHECK(std::abs(fixed.plus_x_mm) < 0.5);
    CHECK(std::abs(fixed.minus_x_mm - fixed.plus_x_mm) < 0.35);
    // Without the correction the two sides lean toward each other (0.81 mm
    // here, 1.0 to 1.2 mm between the outer sixths on tuning seeds 101-103).
    const SideBias& raw = b[1];
    CHECK(raw.minus_x_mm - raw.plus_x_mm > 0.6);
}

TEST_CASE("On the zed backend's stereo depth the far sides are not lost: its own share keeps the sides level",
          "[sim][segment-accuracy][stereo]") {
    // SGBM and its repairs carry depth onto the far flank that the
    // simulator's model leaves without (tuning seeds 101 and 317: the
    // outer sixths level to 0.2-0.3 mm uncorrected, 1.2 mm apart with the
    // synthetic engine's 0.106). The config must pick the share by engine.
    app::Config stereo = app::default_config();
    stereo.simulator.depth = "stereo";
    REQUIRE(app::depth_engine(stereo) == "stereo");
    const double own = app::to_pipeline(stereo.segment, app::depth_engine(stereo)).far_side_loss_share;
    const double synthetic = app::default_config().segment.far_side_loss_share_synthetic;
    REQUIRE(own != synthetic);
    const std::vector<SideBias> b = side_bias(311, "stereo", {own, synthetic});
    REQUIRE(b[0].minus_caps > 20);
    REQUIRE(b[0].plus_caps > 20);
    // 0.46 mm here (one scan, ~45 caps a side).
    CHECK(std::abs(b[0].minus_x_mm - b[0].plus_x_mm) < 0.7);
    // The synthetic engine's share pushes them apart on these frames (1.50 mm).
    CHECK(b[1].plus_x_mm - b[1].minus_x_mm > 1.0);
}

TEST_CASE("Centres do not lean toward the light: the scan's own free caps measure the pull", "[sim][segment-accuracy]") {
    // The simulator's panel lights caps from -y (and +x): the lit rolled
    // edge is bright past the rim, the shaded one as dark as the casing,
    // so outlines and centres sit toward -y (tuning seeds 102 and 321-323:
    // -0.2 to -0.35 mm). Seed 309 is the tests' own.
    const std::vector<Lean> l = y_lean(309, {app::default_config().segment.shading_max_shift_mm, 0.0});
    const Lean& corrected = l[0];
    const Lean& raw = l[1];
    REQUIRE(corrected.caps > 200);
    CHECK(corrected.shading.applied);
    CHECK(corrected.shading.caps >= 12);
    CHECK(corrected.shading.y_mm > 0.15); // the pull, measured on depth, is toward -y ...
    CHECK(raw.y_mm < -0.2);               // ... and shows in the truth without the correction
    // Here -0.30 mm to -0.11 (the depth's edge reads the pull 0.19 mm).
    CHECK(std::abs(corrected.y_mm) < 0.5 * std::abs(raw.y_mm));
    CHECK_FALSE(raw.shading.applied);
    CHECK(corrected.stitch_report.find("\"shading\"") != std::string::npos);
}

TEST_CASE("Dense bed (more clusters, more noise): the targets hold", "[sim][segment-accuracy]") {
    const Scored r = score("dense", 5, {34.0});
    REQUIRE(r.ours.gt_caps > 200); // a crowded bed: most caps touch a neighbour
    check_targets(r.ours);
}

TEST_CASE("A scan whose depth frames are all zero goes through with warnings, no caps", "[sim][segment-accuracy][bad-input]") {
    app::Config config = app::default_config();
    config.simulator.seed = 31;
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const auto info = app::capture_info(config, "");
    const app::SimulatedScan scan = sim.scan(1, 36.0, 0);
    std::vector<pipeline::Frame> frames;
    for (const auto& f : scan.frames)
        frames.push_back({f.image.rgb, cv::Mat::zeros(f.image.depth.size(), CV_16UC1), f.rail_mm});
    storage::ScanInfo si;
    si.scan_id = "000001";
    si.started_at = "2025-03-18T08:00:00Z";
    const app::ProcessedScan p =
        app::process_scan(si, frames, app::to_pipeline(info.camera), app::to_pipeline(info.bed), config, 0.0);
    CHECK(p.exported.mushrooms.empty());
    CHECK(p.exported.labels.size() == p.exported.mosaic.size());
    std::string warnings;
    for (const auto& w : p.exported.warnings)
        warnings += w + "\n";
    CHECK_THAT(warnings, Catch::Matchers::Contains("segment: the mosaic has no depth at all"));
}
