// The simulated bed's growth model: the properties later figures rely on.
#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/ground_truth.h"

#include <catch2/catch.hpp>

#include <cmath>
#include <map>

using namespace capwatch::sim;

namespace {
BedScenario seeded(uint64_t seed, const char* preset = "default") {
    BedScenario s = scenario_preset(preset);
    s.seed = seed;
    return s;
}

size_t peak_count(const BedModel& m) {
    size_t peak = 0;
    for (double t = 0; t <= 80; t += 2)
        peak = std::max(peak, m.state_at(t).caps.size());
    return peak;
}
} // namespace

TEST_CASE("The bed is the same for a seed and differs between seeds", "[model]") {
    const BedModel a(seeded(5)), b(seeded(5)), c(seeded(6));
    const BedState sa = a.state_at(36), sb = b.state_at(36), sc = c.state_at(36);
    REQUIRE(sa.caps.size() == sb.caps.size());
    for (size_t i = 0; i < sa.caps.size(); ++i) {
        CHECK(sa.caps[i].x_mm == sb.caps[i].x_mm);
        CHECK(sa.caps[i].diameter_mm == sb.caps[i].diameter_mm);
    }
    CHECK(a.casing_height(10, 100) == b.casing_height(10, 100));
    const bool differs = sa.caps.size() != sc.caps.size() || sa.caps[0].x_mm != sc.caps[0].x_mm;
    CHECK(differs);
}

TEST_CASE("About 300 caps are in view at the peak, more in the dense scenario", "[model]") {
    for (uint64_t seed : {11u, 12u, 13u}) {
        const size_t peak = peak_count(BedModel(seeded(seed)));
        CHECK(peak >= 250);
        CHECK(peak <= 360);
    }
    CHECK(peak_count(BedModel(seeded(11, "dense"))) > peak_count(BedModel(seeded(11))));
    CHECK_THROWS_WITH(scenario_preset("sparse"), Catch::Matchers::Contains("known: default, dense"));
}

TEST_CASE("Caps grow along logistic curves from pins to 35-65 mm and flatten", "[model]") {
    BedScenario s = seeded(21);
    s.picking = false;
    const BedModel m(s);
    std::map<int, CapState> first, last;
    for (double t = 0; t <= 200; t += 1)
        for (const CapState& c : m.state_at(t).caps) {
            if (!first.count(c.id))
                first[c.id] = c;
            // Diameters only grow.
            if (last.count(c.id))
                CHECK(c.diameter_mm >= last[c.id].diameter_mm);
            last[c.id] = c;
        }
    REQUIRE(first.size() > 150);
    for (const auto& [id, c] : first) {
        CHECK(c.diameter_mm >= s.pin_diameter_mm - 1e-6);
        CHECK(c.diameter_mm < s.pin_diameter_mm + 3.0);
    }
    for (const auto& [id, c] : last) {
        CHECK(c.diameter_mm <= s.final_diameter_max_mm);
        CHECK(c.diameter_mm >= 0.9 * s.final_diameter_min_mm);
        // Mature caps are flatter than buttons: height over diameter falls.
        CHECK(c.top_mm / c.diameter_mm < first[id].top_mm / first[id].diameter_mm);
        CHECK(c.edge_mm < c.top_mm);
    }
}

TEST_CASE("Caps cluster and touch but never occupy the same place", "[model]") {
    const BedModel m(seeded(31));
    const BedState st = m.state_at(38);
    int touching = 0;
    for (size_t i = 0; i < st.caps.size(); ++i)
        for (size_t j = i + 1; j < st.caps.size(); ++j) {
            const CapState &a = st.caps[i], &b = st.caps[j];
            const double d = std::hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm);
            const double sum = a.radius_mm() + b.radius_mm();
            touching += d < 1.02 * sum;
            CHECK(d >= 0.74 * sum); // overlap only at the rims, where the taller hides the lower
        }
    CHECK(touching >= 60);
}

TEST_CASE("Picking removes caps of picking size between two scans", "[model]") {
    const BedScenario s = seeded(41);
    const BedModel m(s);
    const double before = s.picking_first_h - 0.1, after = s.picking_first_h + 0.1;
    const auto picked = m.harvested_between(before, after);
    REQUIRE(picked.size() >= 10);
    const BedState b = m.state_at(before), a = m.state_at(after);
    for (int id : picked) {
        const auto was = std::find_if(b.caps.begin(), b.caps.end(), [&](const CapState& c) { return c.id == id; });
        REQUIRE(was != b.caps.end());
        CHECK(was->diameter_mm >= 0.9 * s.pick_diameter_mm * 0.95);
        CHECK(std::none_of(a.caps.begin(), a.caps.end(), [&](const CapState& c) { return c.id == id; }));
    }
    CHECK(m.harvested_between(after, after + 1).empty());
}

TEST_CASE("The casing has relief of several mm and rims stand above it", "[model]") {
    const BedModel m(seeded(51));
    double lo = 1e9, hi = -1e9;
    for (double x = -250; x <= 250; x += 3)
        for (double y = 0; y <= 400; y += 3) {
            lo = std::min(lo, m.casing_height(x, y));
            hi = std::max(hi, m.casing_height(x, y));
        }
    CHECK(hi - lo > 4.0);
    CHECK(hi - lo < 20.0);
    const Bin& bin = m.bins().front();
    CHECK(m.on_rim(bin.x0 + 2, 100));
    CHECK(m.ground_height(bin.x0 + 2, 100) == Approx(m.scenario().rim_height_mm));
    CHECK(m.ground_height(bin.x0 - 20, 100) < -100);
    CHECK(bin.x1 - bin.x0 == Approx(571.5));
    CHECK(bin.y1 - bin.y0 == Approx(444.5));
}

TEST_CASE("The rail is a little off where it says it is", "[model]") {
    const BedModel m(seeded(61));
    double worst_y = 0, worst_x = 0;
    for (int scan = 0; scan < 5; ++scan)
        for (int i = 0; i < 17; ++i) {
            const cv::Point2d p = m.true_camera_position(60.0 * i, scan);
            worst_y = std::max(worst_y, std::abs(p.y - 60.0 * i));
            worst_x = std::max(worst_x, std::abs(p.x));
        }
    CHECK(worst_y > 0.05);
    CHECK(worst_y < 1.5);
    CHECK(worst_x > 0.05);
    CHECK(worst_x < 2.0);
}

TEST_CASE("Ground truth labels are the cap seen highest from straight above", "[model]") {
    const BedModel m(seeded(71));
    const BedState st = m.state_at(38);
    TopRaster r;
    r.x0_mm = -290;
    r.y0_mm = -150;
    r.width = 580;
    r.height = 1200;
    const TopView tv = render_top_view(m, st, r);
    int checked = 0;
    for (int row = 0; row < r.height; row += 7)
        for (int col = 0; col < r.width; col += 7) {
            int id = 0;
            const double x = r.x0_mm + col + 0.5, y = r.y0_mm + row + 0.5;
            const double h = m.surface_height(st, x, y, &id);
            CHECK(tv.labels.at<uint16_t>(row, col) == id);
            CHECK(tv.height_mm(row, col) == Approx(h).margin(1e-4));
            checked += id != 0;
        }
    CHECK(checked > 500);
}
