#include "capwatch/daemon/common/views.h"

#include "capwatch/storage/scan_export.h"

#include <algorithm>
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
            {"reason", g.reason}};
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

Json scan_json(const storage::ScanRow& s) {
    return {{"scan_id", s.scan_id},
            {"started_at", s.started_at},
            {"finished_at", s.finished_at},
            {"status", s.status},
            {"reason", s.reason},
            {"frames", s.frames},
            {"mushrooms", s.mushrooms},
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
