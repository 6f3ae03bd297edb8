#include "capwatch/daemon/common/views.h"

#include "capwatch/daemon/common/time_text.h"

#include "capwatch/storage/scan_export.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace capwatch::app {

Json mushroom_json(const storage::MushroomRow& m, const GrowthFigures& g) {
    return {{"id", m.id},
            {"state", m.state},
            {"first_seen", m.first_seen},
            {"last_seen", m.last_seen},
            {"diameter_mm", m.diameter_mm},
            {"height_mm", m.height_mm},
            {"x_mm", m.x_mm},
            {"y_mm", m.y_mm},
            {"growth_mm_per_h", g.rate_mm_per_h},
            {"ready", g.ready},
            {"reason", g.reason},
            {"hours_to_ready", g.hours_to_target >= 0 ? Json(g.hours_to_target) : Json()}};
}

Json observation_json(const storage::ObservationRow& o) {
    return {{"scan_id", o.scan_id},         {"started_at", o.started_at},   {"x_mm", o.x_mm},
            {"y_mm", o.y_mm},               {"diameter_mm", o.diameter_mm}, {"feret_mm", o.feret_mm},
            {"height_mm", o.height_mm},     {"area_mm2", o.area_mm2},       {"flatness", o.flatness},
            {"outline_radius_mm", o.outline_radius_mm}};
}

Json history_json(int id, const std::vector<storage::ObservationRow>& rows) {
    Json list = Json::array();
    for (const auto& o : rows)
        list.push_back(observation_json(o));
    const GrowthFigures g = growth_of(rows);
    return {{"id", id},
            {"target_diameter_mm", ReadinessRule{}.target_diameter_mm},
            {"growth_mm_per_h", g.rate_mm_per_h},
            {"ready", g.ready},
            {"reason", g.reason},
            {"observations", list}};
}

Json bed_summary_json(const storage::GrowthDb& db, const ReadinessRule& rule, double bin_mm) {
    const std::vector<storage::MushroomRow> growing = db.mushrooms(std::string("growing"));
    const std::vector<storage::MushroomRow> ready = db.mushrooms(std::string("ready"));
    long within_12h = 0, within_24h = 0;
    std::vector<double> diameters;
    for (const auto& m : growing) {
        const double h = growth_of(db, m.id, rule).hours_to_target;
        within_12h += h >= 0 && h <= 12.0;
        within_24h += h >= 0 && h <= 24.0;
        diameters.push_back(m.diameter_mm);
    }
    for (const auto& m : ready)
        diameters.push_back(m.diameter_mm);
    // "Today" is the day before the last scan, so a replayed or simulated
    // bed reads as a live one.
    const auto last = db.scans(1);
    const double last_s = last.empty() ? 0.0 : parse_utc(last.back().started_at).value_or(0.0);
    long harvested_today = 0;
    for (const auto& m : db.mushrooms(std::string("harvested")))
        harvested_today += m.last_seen_s > last_s - 24 * 3600.0;
    Json bins = Json::array();
    if (!diameters.empty()) {
        const double top = *std::max_element(diameters.begin(), diameters.end());
        const int n = static_cast<int>(std::floor(std::max(top, rule.target_diameter_mm) / bin_mm)) + 1;
        std::vector<long> count(static_cast<size_t>(n), 0);
        for (const double d : diameters)
            ++count[static_cast<size_t>(std::clamp(static_cast<int>(std::floor(d / bin_mm)), 0, n - 1))];
        for (int k = 0; k < n; ++k)
            bins.push_back({{"from_mm", k * bin_mm}, {"to_mm", (k + 1) * bin_mm}, {"caps", count[static_cast<size_t>(k)]}});
    }
    return {{"last_scan", last.empty() ? Json() : Json(last.back().scan_id)},
            {"caps_on_bed", growing.size() + ready.size()},
            {"ready_now", ready.size()},
            {"ready_within_12h", within_12h},
            {"ready_within_24h", within_24h},
            {"harvested_today", harvested_today},
            {"lost", db.mushrooms(std::string("lost")).size()},
            {"target_diameter_mm", rule.target_diameter_mm},
            {"diameter_histogram", bins}};
}

Json scan_json(const storage::ScanRow& s) {
    return {{"scan_id", s.scan_id},
            {"started_at", s.started_at},
            {"finished_at", s.finished_at},
            {"status", s.status},
            {"reason", s.reason},
            {"frames", s.frames},
            {"mushrooms", s.mushrooms},
            {"geometry", s.geometry.empty() ? Json() : Json(s.geometry)},
            {"geometry_note", s.geometry_note},
            {"timing_ms", nlohmann::json::parse(s.timing_json, nullptr, false)}};
}

std::string mushroom_csv(const storage::MushroomRow& m, const GrowthFigures& g) {
    char buf[256];
    std::snprintf(buf, sizeof buf, "%d,%s,%s,%s,%.1f,%.1f,%.1f,%.1f,%.3f,%d,", m.id, m.state.c_str(),
                  m.first_seen.c_str(), m.last_seen.c_str(), m.diameter_mm, m.height_mm, m.x_mm, m.y_mm,
                  g.rate_mm_per_h, g.ready ? 1 : 0);
    return buf + storage::csv_field(g.reason);
}

std::string observation_csv(const storage::ObservationRow& o) {
    char buf[256];
    std::snprintf(buf, sizeof buf, "%s,%s,%.1f,%.1f,%.1f,%.1f,%.1f,%.0f,%.3f", o.scan_id.c_str(), o.started_at.c_str(),
                  o.x_mm, o.y_mm, o.diameter_mm, o.feret_mm, o.height_mm, o.area_mm2, o.flatness);
    return buf;
}

std::vector<storage::MushroomRow> harvest_order(std::vector<storage::MushroomRow> ready) {
    std::sort(ready.begin(), ready.end(), [](const auto& a, const auto& b) {
        return a.y_mm != b.y_mm ? a.y_mm < b.y_mm : a.x_mm < b.x_mm;
    });
    return ready;
}

Json harvest_json(const std::vector<storage::MushroomRow>& ordered) {
    Json list = Json::array();
    for (const auto& m : ordered)
        list.push_back({{"id", m.id},
                        {"x_mm", m.x_mm},
                        {"y_mm", m.y_mm},
                        {"diameter_mm", m.diameter_mm},
                        {"height_mm", m.height_mm},
                        {"last_seen", m.last_seen}});
    return Json{{"coordinates", "bed mm (capture-format.md)"}, {"ready", list}};
}

std::string harvest_csv(const storage::MushroomRow& m) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "%d,%.1f,%.1f,%.1f,%.1f,%s", m.id, m.x_mm, m.y_mm, m.diameter_mm, m.height_mm,
                  m.last_seen.c_str());
    return buf;
}

} // namespace capwatch::app
