#include "capwatch/daemon/service/schedule.h"

#include <cmath>

namespace capwatch::app {

double slot_at_or_after(double wall_s, double interval_s) {
    const double k = std::ceil(wall_s / interval_s - 1e-9);
    return k * interval_s;
}

SlotPlan plan_after(double done_s, double wall_s, double interval_s) {
    SlotPlan plan;
    double next = done_s + interval_s;
    // Every slot whose time has come while the last scan ran (or the device
    // was off) is a gap; the next one not yet begun is taken.
    while (next < wall_s - 1e-6) {
        plan.missed.push_back(next);
        next += interval_s;
    }
    plan.next_s = next;
    return plan;
}

bool wall_clock_jumped(double wall_before_s, double steady_before_s, double wall_now_s, double steady_now_s,
                       double tolerance_s) {
    const double drift = (wall_now_s - wall_before_s) - (steady_now_s - steady_before_s);
    return std::abs(drift) > tolerance_s;
}

} // namespace capwatch::app
