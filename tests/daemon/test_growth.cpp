#include "capwatch/daemon/tools/evaluate.h"
#include "capwatch/daemon/common/growth.h"

#include <catch2/catch.hpp>

using namespace capwatch;

namespace {

std::vector<storage::ObservationRow> series(double d0, double rate_mm_per_h, int n, double flatness = 0.8) {
    std::vector<storage::ObservationRow> rows;
    for (int k = 0; k < n; ++k) {
        storage::ObservationRow r;
        r.started_s = 1000.0 + 600.0 * k; // every 10 min
        r.diameter_mm = d0 + rate_mm_per_h * (600.0 * k / 3600.0);
        r.flatness = flatness;
        rows.push_back(r);
    }
    return rows;
}

} // namespace

TEST_CASE("growth rate is robust to one bad scan, readiness says why", "[growth]") {
    auto rows = series(30.0, 1.2, 18);
    rows[15].diameter_mm = 55.0; // merged with a neighbour once
    const app::GrowthFigures g = app::growth_of(rows);
    CHECK(g.rate_mm_per_h == Approx(1.2).margin(0.05));
    CHECK_FALSE(g.ready);
    CHECK(g.hours_to_target == Approx((40.0 - rows.back().diameter_mm) / 1.2).margin(0.3));
    CHECK(g.reason.find("h to 40 mm") != std::string::npos);

    const app::GrowthFigures big = app::growth_of(series(39.0, 1.0, 12));
    CHECK(big.ready);
    CHECK(big.reason.find("target diameter reached") != std::string::npos);

    auto opening = series(34.0, 0.2, 12, 0.85);
    for (size_t k = 8; k < opening.size(); ++k)
        opening[k].flatness = 0.85 - 0.03 * static_cast<double>(k - 7);
    const app::GrowthFigures open = app::growth_of(opening);
    CHECK(open.ready);
    CHECK(open.reason.find("opening") != std::string::npos);

    CHECK_FALSE(app::growth_of({}).ready);
    CHECK(app::growth_of(series(20.0, 0.0, 5)).reason.find("not growing") != std::string::npos);
}

TEST_CASE("tracking figures: consistency, IDF1, id switches and harvests", "[eval][tracking]") {
    // Three scans, truth caps 1, 2, 3; cap 3 is picked before scan 3.
    app::EvalSummary s;
    auto scan = [&](std::vector<std::pair<int, int>> matches, std::vector<int> counted, std::vector<int> picked,
                    std::vector<int> reported) {
        app::ScanScore sc;
        sc.matches = std::move(matches);
        sc.counted_truth_ids = std::move(counted);
        sc.at50.tp = static_cast<long>(sc.matches.size());
        sc.predicted = sc.at50.tp;
        sc.truth_harvested_ids = std::move(picked);
        sc.export_harvested_ids = std::move(reported);
        s.add(sc);
    };
    scan({{1, 10}, {2, 20}, {3, 30}}, {1, 2, 3}, {}, {});
    scan({{1, 10}, {2, 21}, {3, 30}}, {1, 2, 3}, {}, {}); // cap 2 switches id
    scan({{1, 10}, {2, 21}}, {1, 2}, {3}, {30});          // cap 3 picked and reported
    const app::TrackingFigures t = s.tracking();
    CHECK(t.truth_tracks == 3);
    CHECK(t.consistent_tracks == 2); // 1 and 3
    CHECK(t.id_switches == 1);
    CHECK(t.harvests == 1);
    CHECK(t.harvests_detected == 1);
    // IDF1: truth 2 pairs with 21 (2 scans) or 20 (1): IDTP = 3 + 2 + 2 = 7 of 8 each side.
    CHECK(t.idf1 == Approx(7.0 / 8.0));
}
