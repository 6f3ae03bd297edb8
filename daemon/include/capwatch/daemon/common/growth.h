#pragma once
// Growth figures of one mushroom from its observations: a growth rate that
// one bad scan does not throw, and a harvest-readiness verdict with its
// reason.

#include "capwatch/storage/growth_db.h"

#include <string>
#include <vector>

namespace capwatch::app {

struct ReadinessRule {
    double target_diameter_mm = 40.0;  // ready at this cap diameter
    double window_h = 3.0;             // growth rate over the last this many hours
    double flattening_drop = 0.06;     // ready when flatness fell this far below its recent peak
};

struct GrowthFigures {
    double rate_mm_per_h = 0;   // Theil-Sen slope of the diameter over the window
    bool ready = false;
    std::string reason;         // why ready, or when it will be
    double hours_to_target = -1; // at the current rate; -1 when not growing or already there
};

GrowthFigures growth_of(const std::vector<storage::ObservationRow>& history, const ReadinessRule& rule = {});

// The same from the database, reading only the observations the rule's
// window needs (lists of every mushroom stay cheap as histories grow).
GrowthFigures growth_of(const storage::GrowthDb& db, int mushroom_id, const ReadinessRule& rule = {});

} // namespace capwatch::app
