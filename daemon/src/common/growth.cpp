#include "capwatch/daemon/common/growth.h"

#include <algorithm>
#include <cstdio>

namespace capwatch::app {

GrowthFigures growth_of(const std::vector<storage::ObservationRow>& history, const ReadinessRule& rule) {
    GrowthFigures g;
    if (history.empty()) {
        g.reason = "no observations";
        return g;
    }
    const storage::ObservationRow& last = history.back();
    // Theil-Sen: the median of the pairwise slopes, so one scan that cut the
    // cap in two or merged it with a neighbour moves it little.
    std::vector<const storage::ObservationRow*> recent;
    for (const auto& o : history)
        if (o.started_s >= last.started_s - rule.window_h * 3600.0)
            recent.push_back(&o);
    std::vector<double> slopes;
    for (size_t i = 0; i < recent.size(); ++i)
        for (size_t j = i + 1; j < recent.size(); ++j) {
            const double dt_h = (recent[j]->started_s - recent[i]->started_s) / 3600.0;
            if (dt_h > 1e-6)
                slopes.push_back((recent[j]->diameter_mm - recent[i]->diameter_mm) / dt_h);
        }
    if (!slopes.empty()) {
        const auto mid = slopes.begin() + static_cast<std::ptrdiff_t>(slopes.size() / 2);
        std::nth_element(slopes.begin(), mid, slopes.end());
        g.rate_mm_per_h = *mid;
    }
    double peak_flatness = 0;
    for (const auto* o : recent)
        peak_flatness = std::max(peak_flatness, o->flatness);
    char text[160];
    if (last.diameter_mm >= rule.target_diameter_mm) {
        g.ready = true;
        std::snprintf(text, sizeof text, "target diameter reached (%.1f >= %.0f mm)", last.diameter_mm,
                      rule.target_diameter_mm);
    } else if (recent.size() >= 3 && peak_flatness - last.flatness >= rule.flattening_drop) {
        g.ready = true;
        std::snprintf(text, sizeof text, "opening: flatness fell from %.2f to %.2f", peak_flatness, last.flatness);
    } else if (g.rate_mm_per_h > 0.05) {
        g.hours_to_target = (rule.target_diameter_mm - last.diameter_mm) / g.rate_mm_per_h;
        std::snprintf(text, sizeof text, "%.1f h to %.0f mm at %.2f mm/h", g.hours_to_target, rule.target_diameter_mm,
                      g.rate_mm_per_h);
    } else {
        std::snprintf(text, sizeof text, "not growing (%.2f mm/h)", g.rate_mm_per_h);
    }
    g.reason = text;
    return g;
}

GrowthFigures growth_of(const storage::GrowthDb& db, int mushroom_id, const ReadinessRule& rule) {
    return growth_of(db.recent_history(mushroom_id, rule.window_h * 3600.0), rule);
}

} // namespace capwatch::app
