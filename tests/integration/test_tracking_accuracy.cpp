// Tracking on the simulated bed across a picking session, scored as
// `capwatch eval` scores it, on a seed the tracker was not tuned on.
#include "capwatch/daemon/common/config.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/daemon/common/process_scan.h"
#include "capwatch/daemon/common/sim_scan.h"

#include <catch2/catch.hpp>

#include <cmath>

using namespace capwatch;

namespace {

app::TrackingFigures replay(pipeline::TrackMethod method, long long seed, int scans, double step_h) {
    app::Config config = app::default_config();
    config.simulator.seed = seed;
    const app::ScanSimulator sim(config, app::scenario_of(config.simulator));
    const auto info = app::capture_info(config, "");
    pipeline::TrackConfig tc;
    tc.method = method;
    pipeline::Tracker tracker(tc);
    app::EvalSummary summary;
    double previous_h = std::nan("");
    for (int k = 1; k <= scans; ++k) {
        const double t = 31.0 + step_h * (k - 1);
        const app::SimulatedScan scan = sim.scan(k, t, 0);
        std::vector<pipeline::Frame> frames;
        for (const auto& f : scan.frames)
            frames.push_back({f.image.rgb, f.image.depth, f.rail_mm});
        storage::ScanInfo si;
        si.scan_id = storage::scan_id_of(k);
        si.started_at = "2025-03-18T08:00:00Z";
        const app::ProcessedScan p = app::process_scan(si, frames, app::to_pipeline(info.camera),
                                                       app::to_pipeline(info.bed), config, 0.0, &tracker);
        summary.add(app::score_scan(sim.ground_truth(scan, previous_h), p.exported));
        previous_h = t;
    }
    return summary.tracking();
}

} // namespace

TEST_CASE("Tracking across a picking session keeps one id per mushroom", "[sim][tracking-accuracy]") {
    // 8 scans an hour apart over the 34 h picking session.
    const app::TrackingFigures bed = replay(pipeline::TrackMethod::Bed, 2024, 8, 1.0);
    REQUIRE(bed.truth_tracks > 250);
    REQUIRE(bed.harvests > 10);
    CHECK(bed.idf1 >= 0.97);                 // the target
    CHECK(bed.harvest_recall() >= 0.9);      // picked caps called harvested in the scan they went
    // The target. (A single missed scan breaks a track's
    // consistency; the split of caps the previous scan told apart keeps
    // most pins beside a cap from being missed.)
    CHECK(bed.consistency() >= 0.97);
    CHECK(bed.id_switches <= 3);
}
