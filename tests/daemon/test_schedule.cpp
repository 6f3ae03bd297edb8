// Scan slots: aligned to the wall clock, never a burst of catch-up scans.
#include "capwatch/daemon/service/schedule.h"

#include <catch2/catch.hpp>

using namespace capwatch::app;

TEST_CASE("schedule: slots fall on wall-clock boundaries", "[schedule]") {
    const double t = 1742284800.0; // 2025-03-18T08:00:00Z
    CHECK(slot_at_or_after(t, 600) == t);
    CHECK(slot_at_or_after(t + 1, 600) == t + 600);
    CHECK(slot_at_or_after(t + 599.5, 600) == t + 600);
    CHECK(slot_at_or_after(t + 61, 60) == t + 120);
}

TEST_CASE("schedule: an overrun skips the slots it covered and records them, no catch-up", "[schedule]") {
    const double t = 1742284800.0;
    // On time: the next slot, nothing missed.
    SlotPlan p = plan_after(t, t + 95, 600);
    CHECK(p.next_s == t + 600);
    CHECK(p.missed.empty());
    // A scan that ran 25 minutes (or a rail that was off): two slots gone.
    p = plan_after(t, t + 1500, 600);
    CHECK(p.next_s == t + 1800);
    CHECK(p.missed == std::vector<double>{t + 600, t + 1200});
    // Ending exactly on a boundary takes that slot.
    p = plan_after(t, t + 600, 600);
    CHECK(p.next_s == t + 600);
    CHECK(p.missed.empty());
}

TEST_CASE("schedule: a wall-clock jump is told from time passing", "[schedule]") {
    CHECK_FALSE(wall_clock_jumped(1000.0, 50.0, 1600.0, 650.0));
    CHECK(wall_clock_jumped(1000.0, 50.0, 1742284800.0, 51.0)); // NTP sync after boot: 55 years in a second
    CHECK(wall_clock_jumped(1000.0, 50.0, 990.0, 60.0));        // set back
    CHECK_FALSE(wall_clock_jumped(1000.0, 50.0, 1010.5, 60.0));
}
