#pragma once
// When to scan: slots on wall-clock boundaries (every 10 minutes: :00,
// :10, ...), so scans line up with a grower's clock, waited for on the
// monotonic clock. Pure arithmetic, tested on its own.

#include <vector>

namespace capwatch::app {

// The first slot at or after `wall_s` (seconds since the epoch); slots are
// whole multiples of `interval_s` since the epoch.
double slot_at_or_after(double wall_s, double interval_s);

struct SlotPlan {
    double next_s = 0;             // the slot to scan next
    std::vector<double> missed;    // slots skipped, each a gap in the database
};

// After the scan of slot `done_s` ended at `wall_s`: the next slot, and the
// slots that passed meanwhile. An overrun never causes catch-up scans.
SlotPlan plan_after(double done_s, double wall_s, double interval_s);

// The wall clock moved by more than the monotonic clock did (an NTP sync on
// a Jetson without an RTC battery, a hand-set clock), beyond `tolerance_s`.
bool wall_clock_jumped(double wall_before_s, double steady_before_s, double wall_now_s, double steady_now_s,
                       double tolerance_s = 2.0);

} // namespace capwatch::app
