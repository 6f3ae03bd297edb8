#include "capwatch/daemon/tools/generalise.h"

#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/storage/scan_export.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <unistd.h>

namespace capwatch::app {
namespace fs = std::filesystem;

std::vector<GeneraliseVariant> generalise_variants() {
    // Fixed before the first run; README "How good it is" lists the same.
    // Changing a setting or a seed here makes a new suite, not a better score.
    auto variant = [](std::string name, std::string what, long long seed, const std::function<void(SimulateOptions&)>& set) {
        GeneraliseVariant v{std::move(name), std::move(what), {}};
        v.options.seed = seed;
        v.options.start_h = 30.0;
        v.options.interval_min = 20.0;
        set(v.options);
        return v;
    };
    return {
        variant("nominal", "the rig as reported", 9001, [](SimulateOptions&) {}),
        variant("principal-point", "cx +8 px, cy -7.5 px, fx 1 % over fy", 9002,
                [](SimulateOptions& o) { o.cx = 647.5; o.cy = 352.0; o.fx = 700.0; o.fy = 693.0; }),
        variant("low-camera", "705 mm above the casing", 9003, [](SimulateOptions& o) { o.camera_height_mm = 705.0; }),
        variant("high-camera", "795 mm above the casing", 9004, [](SimulateOptions& o) { o.camera_height_mm = 795.0; }),
        variant("tilted", "roll 1.0 deg, pitch -0.8 deg", 9005,
                [](SimulateOptions& o) { o.roll_deg = 1.0; o.pitch_deg = -0.8; }),
        variant("tilted-back", "roll -0.7 deg, pitch 1.0 deg", 9006,
                [](SimulateOptions& o) { o.roll_deg = -0.7; o.pitch_deg = 1.0; }),
        variant("yawed", "yaw 0.5 deg", 9007, [](SimulateOptions& o) { o.yaw_deg = 0.5; }),
        variant("drift-long-rail", "drift 5 mm/m, rail 0.5 % long", 9008,
                [](SimulateOptions& o) { o.drift_mm_per_m = 5.0; o.rail_scale_error = 0.005; }),
        variant("drift-short-rail", "drift -4 mm/m, rail 0.4 % short", 9009,
                [](SimulateOptions& o) { o.drift_mm_per_m = -4.0; o.rail_scale_error = -0.004; }),
        variant("depth-long", "depth 1 % long, +3 mm", 9010,
                [](SimulateOptions& o) { o.depth_scale_error = 0.01; o.depth_offset_mm = 3.0; }),
        variant("depth-short", "depth 0.8 % short, -2 mm", 9011,
                [](SimulateOptions& o) { o.depth_scale_error = -0.008; o.depth_offset_mm = -2.0; }),
        variant("tall-caps", "caps and stems 1.4x taller", 9012, [](SimulateOptions& o) { o.cap_height_scale = 1.4; }),
        variant("dense-clusters", "dense bed, 80 % in clusters of 6, caps 0.8x tall", 9013,
                [](SimulateOptions& o) {
                    o.scenario = "dense";
                    o.cluster_share = 0.8;
                    o.cluster_size = 6.0;
                    o.cap_height_scale = 0.8;
                }),
        variant("stereo-depth", "depth from the ZED backend's matcher on rendered pairs", 9015,
                [](SimulateOptions& o) { o.depth = "stereo"; }),
        variant("everything", "all of it at once, milder; height 1 mm off", 9014,
                [](SimulateOptions& o) {
                    o.cx = 645.0;
                    o.fx = 697.0;
                    o.camera_height_mm = 760.0;
                    o.height_error_mm = 1.0;
                    o.roll_deg = 0.6;
                    o.pitch_deg = 0.5;
                    o.yaw_deg = 0.2;
                    o.drift_mm_per_m = 3.0;
                    o.rail_scale_error = 0.003;
                    o.depth_scale_error = 0.005;
                    o.depth_offset_mm = 1.5;
                    o.cap_height_scale = 1.2;
                }),
    };
}

namespace {

struct Row {
    std::string variant, method;
    double f1_50 = 0, f1_70 = 0, pixel_f1 = 0, pixel_precision = 0;
    double centre_mae = 0, diameter_mae = 0, height_mae = 0, worst_cell = 0;
    double consistency = 0, idf1 = 0;
    long picked = 0, picked_found = 0;
    double ms = 0; // median stitch + segment + track a scan, as the replay ran it
};

Row score(const std::string& variant, const std::string& method, const fs::path& set, const fs::path& exports) {
    bool tracked = false;
    const EvalSummary s = evaluate_exports(set, exports, 80.0, tracked);
    Row r{variant, method};
    r.f1_50 = s.at50.f1();
    r.f1_70 = s.at70.f1();
    r.pixel_f1 = s.pixels.f1();
    r.pixel_precision = s.pixels.precision();
    r.centre_mae = EvalSummary::mae(s.centroid_error_mm);
    r.diameter_mae = EvalSummary::mae(s.diameter_error_mm);
    r.height_mae = EvalSummary::mae(s.height_error_mm);
    r.worst_cell = s.regions().worst_mae_mm();
    const TrackingFigures t = s.tracking();
    r.consistency = t.consistency();
    r.idf1 = t.idf1;
    r.picked = t.harvests;
    r.picked_found = t.harvests_detected;
    std::vector<double> ms;
    for (const std::string& id : storage::exported_scan_ids(exports)) {
        const storage::ScanExport e = storage::read_scan_export(exports / id);
        ms.push_back(e.timing("stitch") + e.timing("segment") + e.timing("track"));
    }
    std::sort(ms.begin(), ms.end());
    r.ms = ms.empty() ? 0.0 : ms[ms.size() / 2];
    return r;
}

void print_row(const Row& r) {
    std::printf("%-17s %-9s %6.3f %6.3f %6.3f/%5.3f %6.2f %6.2f %6.2f %6.2f %6.3f %6.3f %3ld/%-3ld %5.0f\n",
                r.variant.c_str(), r.method.c_str(), r.f1_50, r.f1_70, r.pixel_f1, r.pixel_precision, r.centre_mae,
                r.diameter_mae, r.height_mae, r.worst_cell, r.consistency, r.idf1, r.picked_found, r.picked, r.ms);
}

} // namespace

int run_generalise(const Config& base, const GeneraliseOptions& opt) {
    const fs::path root = fs::temp_directory_path() / ("capwatch-generalise-" + std::to_string(::getpid()));
    fs::create_directories(root);
    std::printf("capwatch-bench --suite generalise: %d scans a variant, 20 min apart from bed hour 30 (a picking "
                "session at 34 h); work in %s\n\n",
                opt.scans, root.string().c_str());
    std::printf("%-17s %-9s %6s %6s %12s %6s %6s %6s %6s %6s %6s %7s %5s\n", "variant", "method", "F1@.5", "F1@.7",
                "pixF1/prec", "centre", "diam", "height", "cell", "consis", "IDF1", "picked", "ms");
    std::vector<Row> ours, paper;
    for (const GeneraliseVariant& v : generalise_variants()) {
        if (!opt.only.empty() && std::find(opt.only.begin(), opt.only.end(), v.name) == opt.only.end())
            continue;
        const fs::path dir = root / v.name;
        fs::remove_all(dir);
        SimulateOptions sim = v.options;
        sim.out = dir / "capture";
        sim.scans = opt.scans;
        sim.quiet = true;
        run_simulate(base, sim);
        for (const bool ours_method : {true, false}) {
            Config config = base;
            ReplayOptions rp;
            rp.capture_set = sim.out;
            rp.depth = sim.depth; // what made the frames, as a rig knows its camera
            rp.quiet = true;
            const std::string method = ours_method ? "capwatch" : "paper";
            rp.db = dir / (method + ".db");
            rp.exports = dir / (method + "-exports");
            if (!ours_method) {
                config.stitch.method = "row-append";
                config.segment.method = "rd-guidenet";
                rp.track_method = "iou";
            }
            run_replay(config, rp);
            const Row r = score(v.name, method, sim.out, *rp.exports);
            print_row(r);
            std::fflush(stdout);
            (ours_method ? ours : paper).push_back(r);
        }
        if (!opt.keep)
            fs::remove_all(dir);
    }
    for (auto* rows : {&ours, &paper}) {
        if (rows->empty())
            continue;
        Row worst{"worst", rows->front().method};
        worst.f1_50 = worst.f1_70 = worst.pixel_f1 = worst.pixel_precision = worst.consistency = worst.idf1 = 1e9;
        double worst_pick_share = 1e9;
        for (const Row& r : *rows) {
            worst.f1_50 = std::min(worst.f1_50, r.f1_50);
            worst.f1_70 = std::min(worst.f1_70, r.f1_70);
            worst.pixel_f1 = std::min(worst.pixel_f1, r.pixel_f1);
            worst.pixel_precision = std::min(worst.pixel_precision, r.pixel_precision);
            worst.centre_mae = std::max(worst.centre_mae, r.centre_mae);
            worst.diameter_mae = std::max(worst.diameter_mae, r.diameter_mae);
            worst.height_mae = std::max(worst.height_mae, r.height_mae);
            worst.worst_cell = std::max(worst.worst_cell, r.worst_cell);
            worst.consistency = std::min(worst.consistency, r.consistency);
            worst.idf1 = std::min(worst.idf1, r.idf1);
            const double share = r.picked ? double(r.picked_found) / double(r.picked) : 1.0;
            if (share < worst_pick_share) {
                worst_pick_share = share;
                worst.picked = r.picked;
                worst.picked_found = r.picked_found;
            }
            worst.ms = std::max(worst.ms, r.ms);
        }
        print_row(worst);
    }
    std::printf("\ntargets (issue 15): F1@.5 >= 0.97, F1@.7 >= 0.95, pixel F1 >= 0.95 / precision >= 0.97, centre, "
                "diameter, height MAE <= 1.0 mm, every 3x3 cell <= 1.0 mm, consistency >= 0.97, IDF1 >= 0.98, picked "
                "caps called harvested >= 95 %%. ms: the replay's median stitch+segment+track (not the one-core bench)\n");
    if (!opt.keep)
        fs::remove_all(root);
    return 0;
}

} // namespace capwatch::app
