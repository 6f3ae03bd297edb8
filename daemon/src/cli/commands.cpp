#include "capwatch/daemon/cli/commands.h"

#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/common/stitch_report.h"
#include "capwatch/daemon/common/time_text.h"
#include "capwatch/pipeline/stitch.h"
#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/scan_export.h"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>

namespace capwatch::app {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double ms_since(Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// Seconds the simulated rig spends per stop (move + settle + grab), so the
// frame timestamps of a capture set look like a real scan's.
constexpr double kSimSecondsPerStop = 2.1;

// A command-line option, when given, overrides the config or preset value.
template <class T, class U>
void override_with(T& target, const std::optional<U>& option) {
    if (option)
        target = *option;
}

// A scan folder <set>/scans/<id> gives that scan; a capture set gives all.
storage::CaptureSet open_input(const fs::path& input, std::vector<std::string>& scan_ids) {
    std::error_code ec;
    if (fs::exists(input / "capture.yaml", ec)) {
        storage::CaptureSet set = storage::CaptureSet::open(input);
        scan_ids = set.scan_ids();
        if (scan_ids.empty())
            throw storage::FormatError((input / "scans").string() + ": the capture set holds no scans");
        return set;
    }
    std::string id;
    storage::CaptureSet set = storage::CaptureSet::open_scan_dir(input, id);
    scan_ids = {id};
    return set;
}

} // namespace

int run_simulate(const Config& base, const SimulateOptions& opt) {
    Config config = base;
    override_with(config.simulator.seed, opt.seed);
    override_with(config.simulator.scenario, opt.scenario);
    override_with(config.simulator.start_h, opt.start_h);
    override_with(config.schedule.interval_min, opt.interval_min);
    override_with(config.camera.fx, opt.fx);
    override_with(config.camera.fy, opt.fy);
    override_with(config.camera.cx, opt.cx);
    override_with(config.camera.cy, opt.cy);
    override_with(config.camera.height_mm, opt.camera_height_mm);
    override_with(config.simulator.cap_height_scale, opt.cap_height_scale);
    override_with(config.simulator.depth, opt.depth);
    override_with(config.simulator.renderer, opt.renderer);
    SimRigConfig& rig = config.simulator.rig;
    override_with(rig.height_error_mm, opt.height_error_mm);
    override_with(rig.roll_deg, opt.roll_deg);
    override_with(rig.pitch_deg, opt.pitch_deg);
    override_with(rig.yaw_deg, opt.yaw_deg);
    if (opt.drift_mm_per_m)
        rig.drift_mm_per_m = opt.drift_mm_per_m;
    override_with(rig.rail_scale_error, opt.rail_scale_error);
    override_with(rig.depth_scale_error, opt.depth_scale_error);
    override_with(rig.depth_offset_mm, opt.depth_offset_mm);
    if (opt.scans < 1)
        throw std::invalid_argument("--scans must be at least 1");
    const auto start_wall = parse_utc(opt.start_time);
    if (!start_wall)
        throw std::invalid_argument("--start-time: expected an ISO 8601 UTC time like 2025-03-18T08:00:00Z, got '" +
                                    opt.start_time + "'");

    sim::BedScenario scenario = scenario_of(config.simulator);
    override_with(scenario.flush_caps, opt.caps);
    override_with(scenario.cluster_share, opt.cluster_share);
    override_with(scenario.cluster_mean_size, opt.cluster_size);
    override_with(scenario.growth_rate_per_h, opt.growth_rate_per_h);
    override_with(scenario.depth_noise_scale, opt.depth_noise_scale);
    override_with(scenario.dark_frame_share, opt.dark_frame_share);
    if (opt.no_picking)
        scenario.picking = false;
    const auto t_setup = Clock::now();
    const ScanSimulator simulator(config, scenario);
    const std::string description = "capwatch simulator, scenario " + config.simulator.scenario + ", seed " +
                                    std::to_string(config.simulator.seed) + ", " +
                                    std::to_string(simulator.model().total_caps()) + " caps in the flush";
    const auto writer = storage::CaptureSetWriter::create(opt.out, capture_info(config, description));
    if (!opt.quiet)
        spdlog::info("simulating {} scan(s) every {} min into {} ({}; bed set up in {:.0f} ms)", opt.scans,
                 config.schedule.interval_min, opt.out.string(), description, ms_since(t_setup));

    const auto t0 = Clock::now();
    const double interval_h = config.schedule.interval_min / 60.0;
    double previous_h = std::numeric_limits<double>::quiet_NaN();
    for (int k = 0; k < opt.scans; ++k) {
        const auto ts = Clock::now();
        const double time_h = config.simulator.start_h + k * interval_h;
        const SimulatedScan scan = simulator.scan(k + 1, time_h, opt.threads);

        storage::ScanInfo info;
        info.scan_id = storage::scan_id_of(k + 1);
        const double started = *start_wall + k * config.schedule.interval_min * 60.0;
        info.started_at = utc_text(started);
        std::vector<storage::FrameImages> images(scan.frames.size());
        for (size_t i = 0; i < scan.frames.size(); ++i) {
            info.frames.push_back(storage::frame_info(
                static_cast<int>(i), scan.frames[i].rail_mm,
                utc_text(started + 1.25 + kSimSecondsPerStop * static_cast<double>(i))));
            images[i] = {scan.frames[i].image.rgb, scan.frames[i].image.depth};
        }
        writer.write_scan(info, images, simulator.ground_truth(scan, previous_h));
        previous_h = time_h;
        if (opt.quiet)
            continue;
        std::printf("scan %s  bed time %6.2f h  %3zu caps  %zu frames  %.2f s\n", info.scan_id.c_str(), time_h,
                    scan.state.caps.size(), scan.frames.size(), ms_since(ts) / 1000.0);
        std::fflush(stdout);
    }
    if (!opt.quiet)
        std::printf("wrote %d scan(s) to %s in %.1f s\n", opt.scans, opt.out.string().c_str(), ms_since(t0) / 1000.0);
    return 0;
}

int run_stitch(const Config& base, const StitchOptions& opt) {
    Config config = base;
    override_with(config.stitch.method, opt.method);
    std::string scan_id;
    const storage::CaptureSet set = storage::CaptureSet::open_scan_dir(opt.scan_dir, scan_id);
    const storage::ScanInfo scan = set.read_scan(scan_id);

    const auto t_load = Clock::now();
    std::vector<storage::FrameImages> images = load_frames(set, scan, 0);
    const double load_ms = ms_since(t_load);

    const pipeline::PinholeCamera camera = to_pipeline(set.info().camera);
    const std::vector<pipeline::Frame> frames = to_pipeline_frames(scan, std::move(images));
    const auto t_stitch = Clock::now();
    const pipeline::Mosaic mosaic =
        pipeline::stitch(frames, camera, to_pipeline(set.info().bed), to_pipeline(config.stitch));
    const double stitch_ms = ms_since(t_stitch);
    for (const auto& w : mosaic.warnings)
        spdlog::warn("scan {}: {}", scan_id, w);

    nlohmann::ordered_json j = stitch_report(mosaic, scan_id, config.stitch.method);
    j["timing_ms"] = {{"load", load_ms}, {"stitch", stitch_ms}};

    storage::StagedOutput out(opt.out);
    out.write_image("mosaic.png", mosaic.rgb);
    out.write_image("mosaic.depth.png", pipeline::mosaic_depth_image(mosaic, camera));
    out.write_text("stitch.json", j.dump(2) + "\n");
    out.commit();

    int fell_back = 0;
    for (const auto& p : mosaic.pairs)
        fell_back += p.fell_back;
    std::printf("stitched scan %s (%zu frames, %s): mosaic %dx%d px at %.3f mm/px, %d of %zu pairs fell back to "
                "the rail; load %.0f ms, stitch %.0f ms\nwrote %s/{mosaic.png,mosaic.depth.png,stitch.json}\n",
                scan_id.c_str(), frames.size(), config.stitch.method.c_str(), mosaic.raster.width,
                mosaic.raster.height, mosaic.raster.mm_per_px_x, fell_back, mosaic.pairs.size(), load_ms, stitch_ms,
                opt.out.string().c_str());
    return 0;
}

int run_segment(const Config& base, const SegmentOptions& opt) {
    Config config = base;
    override_with(config.segment.method, opt.method);
    override_with(config.simulator.depth, opt.depth);
    std::vector<std::string> scan_ids;
    const storage::CaptureSet set = open_input(opt.input, scan_ids);
    const pipeline::PinholeCamera camera = to_pipeline(set.info().camera);
    const pipeline::BedRegion region = to_pipeline(set.info().bed);
    for (const std::string& id : scan_ids) {
        const storage::ScanInfo scan = set.read_scan(id);
        const auto t_load = Clock::now();
        std::vector<storage::FrameImages> images = load_frames(set, scan, opt.threads);
        const double load_ms = ms_since(t_load);
        const std::vector<pipeline::Frame> frames = to_pipeline_frames(scan, std::move(images));
        const ProcessedScan processed = process_scan(scan, frames, camera, region, config, load_ms);
        for (const auto& w : processed.exported.warnings)
            spdlog::warn("scan {}: {}", id, w);
        storage::write_scan_export(opt.out, processed.exported);
        const storage::ScanExport& e = processed.exported;
        std::printf("scan %s  %3zu caps (%s)  stitch %.0f ms  segment %.1f ms  -> %s\n", id.c_str(),
                    e.mushrooms.size(), config.segment.method.c_str(), e.timing("stitch"), e.timing("segment"),
                    (opt.out / id).string().c_str());
        std::fflush(stdout);
    }
    return 0;
}

namespace {

nlohmann::ordered_json counts_json(const MatchCounts& c) {
    return {{"tp", c.tp},
            {"fp", c.fp},
            {"fn", c.fn},
            {"precision", c.precision()},
            {"recall", c.recall()},
            {"f1", c.f1()}};
}

double median_abs(std::vector<double> v) {
    if (v.empty())
        return 0.0;
    for (double& e : v)
        e = std::abs(e);
    std::sort(v.begin(), v.end());
    return v[v.size() / 2];
}

double mean_of(const std::vector<double>& v) {
    double s = 0;
    for (const double e : v)
        s += e;
    return v.empty() ? 0.0 : s / static_cast<double>(v.size());
}

} // namespace

int run_eval(const Config&, const EvalOptions& opt) {
    bool tracked = false;
    const EvalSummary summary = evaluate_exports(opt.capture_set, opt.exports, opt.ignore_area_mm2, tracked);

    if (opt.json) {
        nlohmann::ordered_json j;
        j["format"] = "capwatch-eval/1";
        j["capture_set"] = opt.capture_set.string();
        j["exports"] = opt.exports.string();
        j["scans"] = summary.scans.size();
        j["ignore_area_mm2"] = opt.ignore_area_mm2;
        j["gt_caps"] = summary.gt_caps;
        j["ignored_caps"] = summary.ignored_caps;
        j["predicted"] = summary.predicted;
        j["detection_iou50"] = counts_json(summary.at50);
        j["detection_iou70"] = counts_json(summary.at70);
        j["pixels"] = counts_json(summary.pixels);
        j["matched"] = summary.diameter_error_mm.size();
        j["diameter_mae_mm"] = EvalSummary::mae(summary.diameter_error_mm);
        j["diameter_bias_mm"] = mean_of(summary.diameter_error_mm);
        j["height_mae_mm"] = EvalSummary::mae(summary.height_error_mm);
        j["height_bias_mm"] = mean_of(summary.height_error_mm);
        j["centroid_mae_mm"] = EvalSummary::mae(summary.centroid_error_mm);
        j["centroid_median_mm"] = median_abs(summary.centroid_error_mm);
        const RegionGrid grid = summary.regions();
        auto& regions = j["centre_by_region"] = nlohmann::ordered_json::array();
        for (size_t k = 0; k < grid.cells.size(); ++k) {
            const RegionCell& c = grid.cells[k];
            regions.push_back({{"row", k / 3},
                               {"col", k % 3},
                               {"x_mm", {c.x0_mm, c.x1_mm}},
                               {"y_mm", {c.y0_mm, c.y1_mm}},
                               {"caps", c.caps},
                               {"mean_dx_mm", c.mean_dx_mm},
                               {"mean_dy_mm", c.mean_dy_mm},
                               {"mae_mm", c.mae_mm}});
        }
        j["centre_worst_region_mae_mm"] = grid.worst_mae_mm();
        if (summary.scans.size() > 1 && tracked) {
            const TrackingFigures t = summary.tracking();
            j["tracking"] = {{"truth_tracks", t.truth_tracks},
                             {"consistent_tracks", t.consistent_tracks},
                             {"consistency", t.consistency()},
                             {"idf1", t.idf1},
                             {"id_switches", t.id_switches},
                             {"harvests", t.harvests},
                             {"harvests_detected", t.harvests_detected},
                             {"harvest_recall", t.harvest_recall()}};
        }
        auto& per = j["per_scan"] = nlohmann::ordered_json::array();
        for (const ScanScore& s : summary.scans)
            per.push_back({{"scan_id", s.scan_id},
                           {"gt_caps", s.gt_caps},
                           {"predicted", s.predicted},
                           {"f1_iou50", s.at50.f1()},
                           {"f1_iou70", s.at70.f1()},
                           {"pixel_f1", s.pixels.f1()},
                           {"missed_ids", s.missed_ids},
                           {"false_positive_ids", s.false_positive_ids}});
        std::printf("%s\n", j.dump(2).c_str());
        return 0;
    }
    std::printf("capwatch eval: %zu scan(s) of %s scored against ground truth\n", summary.scans.size(),
                opt.capture_set.string().c_str());
    std::printf("  caps in the truth %ld (%ld under %.0f mm2, ignored), instances exported %ld\n\n",
                summary.gt_caps, summary.ignored_caps, opt.ignore_area_mm2, summary.predicted);
    std::printf("  %-22s %7s %7s %7s %9s %7s %7s\n", "", "TP", "FP", "FN", "precision", "recall", "F1");
    auto row = [](const char* name, const MatchCounts& c) {
        std::printf("  %-22s %7ld %7ld %7ld %9.4f %7.4f %7.4f\n", name, c.tp, c.fp, c.fn, c.precision(), c.recall(),
                    c.f1());
    };
    row("detection, IoU >= 0.5", summary.at50);
    row("detection, IoU >= 0.7", summary.at70);
    row("pixels (bed region)", summary.pixels);
    std::printf("\n  matched caps (IoU >= 0.5): %zu\n", summary.diameter_error_mm.size());
    std::printf("  %-22s MAE %6.2f mm  (truth - export: mean %+.2f mm)\n", "cap diameter",
                EvalSummary::mae(summary.diameter_error_mm), mean_of(summary.diameter_error_mm));
    std::printf("  %-22s MAE %6.2f mm  (mean %+.2f mm)\n", "cap height", EvalSummary::mae(summary.height_error_mm),
                mean_of(summary.height_error_mm));
    std::printf("  %-22s MAE %6.2f mm  (median %.2f mm)\n", "cap centre", EvalSummary::mae(summary.centroid_error_mm),
                median_abs(summary.centroid_error_mm));
    // Signed centre error (export - truth) by ninth of the bed, +y rows last.
    const RegionGrid grid = summary.regions();
    std::printf("\n  cap centre by region (export - truth, mm: dx dy | MAE, caps)\n  %19s", "");
    for (int c = 0; c < 3; ++c)
        std::printf("   x %7.0f..%-15.0f", grid.cells[static_cast<size_t>(c)].x0_mm,
                    grid.cells[static_cast<size_t>(c)].x1_mm);
    std::printf("\n");
    for (int r = 0; r < 3; ++r) {
        std::printf("    y %7.0f..%-7.0f", grid.cells[static_cast<size_t>(r * 3)].y0_mm,
                    grid.cells[static_cast<size_t>(r * 3)].y1_mm);
        for (int col = 0; col < 3; ++col) {
            const RegionCell& c = grid.cells[static_cast<size_t>(r * 3 + col)];
            if (c.caps == 0)
                std::printf("   %-27s", "(no caps)");
            else
                std::printf("   %+5.2f %+5.2f | %4.2f, %5ld", c.mean_dx_mm, c.mean_dy_mm, c.mae_mm, c.caps);
        }
        std::printf("\n");
    }
    std::printf("    worst region: MAE %.2f mm\n", grid.worst_mae_mm());
    if (summary.scans.size() > 1 && !tracked)
        std::printf("\n  tracking: not scored, every scan numbers its caps 1 to N afresh, as capwatch segment "
                    "does (capwatch replay writes tracked exports)\n");
    if (summary.scans.size() > 1 && tracked) {
        const TrackingFigures t = summary.tracking();
        std::printf("\n  tracking over %zu scans: %ld mushrooms, consistency %.4f (%ld), IDF1 %.4f, %ld id switches\n",
                    summary.scans.size(), t.truth_tracks, t.consistency(), t.consistent_tracks, t.idf1, t.id_switches);
        std::printf("  harvests: %ld of %ld picked caps reported harvested in the scan they went (%.4f)\n",
                    t.harvests_detected, t.harvests, t.harvest_recall());
    }
    std::printf("\n  %-8s %6s %6s %8s %8s %8s\n", "scan", "truth", "found", "F1@0.5", "F1@0.7", "pixel F1");
    for (const ScanScore& s : summary.scans)
        std::printf("  %-8s %6ld %6ld %8.4f %8.4f %8.4f\n", s.scan_id.c_str(), s.gt_caps - s.ignored_caps, s.predicted,
                    s.at50.f1(), s.at70.f1(), s.pixels.f1());
    return 0;
}

} // namespace capwatch::app
