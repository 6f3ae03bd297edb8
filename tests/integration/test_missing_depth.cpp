// Missing depth never makes a cap (issue 15): the simulated bed's frames
// lose 40-60 % of their depth in ragged blobs fixed on the bed, as a real
// bed's point cloud does, and what the pipeline makes of them is scored
// against the truth. Seeds 306-307 are the tests' own.
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/daemon/common/stitch_report.h"
#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/sim/noise.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch;

namespace {

struct Outcome {
    double measured_share = 0;      // of the mosaic's cells
    long instances = 0;
    long mostly_unmeasured = 0;     // instances over half unmeasured
    double unmeasured_cell_share = 0; // of all instance cells
    app::ScanScore score;
};

// Depth is lost where fbm noise on the bed is above `level`: blobs tens of
// millimetres across with ragged edges, the same for every frame.
Outcome run(long long seed, double level, double max_unmeasured_share) {
    app::Config config = app::default_config();
    config.simulator.seed = seed;
    config.segment.max_unmeasured_share = max_unmeasured_share;
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const app::SimulatedScan scan = sim.scan(1, 32.0, 0);
    const auto info = app::capture_info(config, "");
    const pipeline::PinholeCamera cam = app::to_pipeline(info.camera);
    std::vector<pipeline::Frame> frames;
    for (const auto& f : scan.frames) {
        cv::Mat depth = f.image.depth.clone();
        for (int v = 0; v < depth.rows; ++v)
            for (int u = 0; u < depth.cols; ++u) {
                uint16_t& d = depth.at<uint16_t>(v, u);
                const double z = d * cam.depth_unit_mm;
                const double x = (u - cam.cx) * (z > 0 ? z : cam.height_mm) / cam.fx;
                const double y = f.rail_mm + (v - cam.cy) * (z > 0 ? z : cam.height_mm) / cam.fy;
                if (sim::fbm(x / 45.0, y / 45.0, 4, static_cast<uint64_t>(seed) * 7919u) > level)
                    d = 0;
            }
        frames.push_back({f.image.rgb, depth, f.rail_mm});
    }
    storage::ScanInfo si;
    si.scan_id = "000001";
    si.started_at = "2025-03-18T08:00:00Z";
    for (size_t i = 0; i < frames.size(); ++i)
        si.frames.push_back(storage::frame_info(static_cast<int>(i), frames[i].rail_mm, si.started_at));
    const app::ProcessedScan p = app::process_scan(si, frames, cam, app::to_pipeline(info.bed), config, 0.0);
    Outcome o;
    o.measured_share = app::height_coverage(p.mosaic).measured;
    const cv::Mat1i labels = p.segmentation.labels;
    std::vector<long> cells(p.segmentation.caps.size() + 1, 0), bad(cells.size(), 0);
    long all = 0, all_bad = 0;
    for (int r = 0; r < labels.rows; ++r)
        for (int c = 0; c < labels.cols; ++c) {
            const int l = labels(r, c);
            if (l <= 0)
                continue;
            const bool unmeasured = std::isnan(p.mosaic.height_mm.at<float>(r, c)) || p.mosaic.filled.at<uint8_t>(r, c);
            ++cells[static_cast<size_t>(l)];
            bad[static_cast<size_t>(l)] += unmeasured;
            ++all;
            all_bad += unmeasured;
        }
    o.instances = static_cast<long>(p.segmentation.caps.size());
    for (size_t l = 1; l < cells.size(); ++l)
        o.mostly_unmeasured += 2 * bad[l] > cells[l];
    o.unmeasured_cell_share = all ? double(all_bad) / double(all) : 0.0;
    o.score = app::score_scan(sim.ground_truth(scan, std::nan("")), p.exported);
    UNSCOPED_INFO("level " << level << " filter " << max_unmeasured_share << ": measured " << o.measured_share
                           << ", instances " << o.instances << ", mostly unmeasured " << o.mostly_unmeasured
                           << ", unmeasured cells " << o.unmeasured_cell_share << ", precision@0.5 "
                           << o.score.at50.precision() << " recall " << o.score.at50.recall());
    return o;
}

} // namespace

TEST_CASE("Half the depth missing in ragged blobs: no instance stands mostly on missing depth",
          "[sim][slow][missing-depth]") {
    for (const double level : {-0.05, 0.1}) { // ~60 % and ~40 % of the depth lost
        const Outcome on = run(306, level, 0.5);
        CHECK(on.measured_share > 0.3);
        CHECK(on.measured_share < 0.75);
        CHECK(on.mostly_unmeasured == 0);
        CHECK(on.instances > 20);
        // Not the target: at IoU 0.5, 17-23 % of what is found are
        // pieces of caps cut by a hole (measured: precision 0.77 at 64 %
        // missing, 0.83 at 46 %), which are real caps but score as false.
        // Without holes the same bed scores 1.0. The bound is today's.
        CHECK(on.score.at50.precision() > 0.7);
        // The filter is what keeps them out: without it, the holes make caps.
        const Outcome off = run(306, level, 1.0);
        CHECK(off.mostly_unmeasured > 0);
        CHECK(off.score.at50.fp > on.score.at50.fp);
    }
}
