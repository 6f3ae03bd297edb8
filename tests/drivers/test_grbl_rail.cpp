// The GRBL driver against the simulated GRBL over a real pseudo-terminal:
// a whole scan, then every injected fault, each ending in the documented
// state (recovered, or failed with the reason and the rail stopped).
#include "grbl_rig.h"

#include <catch2/catch.hpp>

#include <chrono>
#include <cmath>

using namespace capwatch::drivers;
using Catch::Matchers::Contains;
using capwatch::testing::fast_grbl_sim;
using capwatch::testing::fast_rail_options;
using capwatch::testing::pty_opener;

namespace {

struct Rig {
    GrblSim sim;
    std::vector<std::string> log;
    GrblRail rail;
    explicit Rig(GrblSimFaults faults = {}, const std::function<void(RailOptions&)>& tweak = {},
                 const std::function<void(GrblSim::Options&)>& sim_tweak = {})
        : sim(make_sim(faults, sim_tweak)), rail(make_rail(sim, log, tweak)) {}

    static GrblSim::Options make_sim(GrblSimFaults faults, const std::function<void(GrblSim::Options&)>& tweak) {
        GrblSim::Options o = fast_grbl_sim(faults);
        if (tweak)
            tweak(o);
        return o;
    }
    static GrblRail make_rail(const GrblSim& sim, std::vector<std::string>& log,
                              const std::function<void(RailOptions&)>& tweak) {
        RailOptions o = fast_rail_options(sim);
        if (tweak)
            tweak(o);
        return GrblRail(pty_opener(o.port), o, [&log](const std::string& line) { log.push_back(line); });
    }
    bool logged(const std::string& text) const {
        for (const auto& l : log)
            if (l.find(text) != std::string::npos)
                return true;
        return false;
    }
};

// The machine position GRBL holds for a rail position (switch at rail 0).
double machine_of(double rail_mm) { return -rail_mm; }

} // namespace

TEST_CASE("grbl rail: a full 17-stop scan over a pty, homed, each stop on target", "[rail][pty]") {
    Rig rig;
    rig.rail.init();
    CHECK(rig.rail.version() == "1.1h");
    CHECK(rig.rail.warnings().empty());
    CHECK(rig.rail.settings().at(131) == 1000.0);
    CHECK(rig.sim.homings() == 1);
    CHECK(rig.rail.status().homed);
    for (int i = 0; i < 17; ++i) {
        const double target = 60.0 * i;
        rig.rail.move_to(target);
        INFO("stop " << i);
        CHECK(rig.sim.machine_position_mm() == Approx(machine_of(target)).margin(1e-6));
        const RailStatus s = rig.rail.status();
        CHECK(s.state == "Idle");
        CHECK(s.position_mm == Approx(target).margin(0.001));
    }
    rig.rail.move_to(0.0); // park
    CHECK(rig.sim.moves_started() == 18); // 17 stops (the first a zero move from home) and the park
    CHECK(rig.sim.state_name() == "Idle");
}

TEST_CASE("grbl rail: targets outside the travel are refused before anything is sent", "[rail][pty][bad-input]") {
    Rig rig;
    rig.rail.init();
    const int moves = rig.sim.moves_started();
    for (const double bad : {-0.5, 1000.5, std::nan("")}) {
        try {
            rig.rail.move_to(bad);
            FAIL("accepted " << bad);
        } catch (const RailError& e) {
            CHECK(e.kind() == RailError::Kind::Refused);
            CHECK_THAT(e.what(), Contains("outside [0, 1000.0] mm"));
        }
    }
    CHECK(rig.sim.moves_started() == moves);
}

TEST_CASE("grbl rail: WPos reports and a homing switch at the far end map to rail mm", "[rail][pty]") {
    Rig rig({}, [](RailOptions& o) { o.home_at_max = true; }, [](GrblSim::Options& s) { s.status_mask = 0; });
    rig.rail.init();
    rig.rail.move_to(240.0);
    // Switch at rail 1000 = machine 0, so rail 240 is machine -760.
    CHECK(rig.sim.machine_position_mm() == Approx(-760.0).margin(1e-6));
    CHECK(rig.rail.status().position_mm == Approx(240.0).margin(0.001));
}

TEST_CASE("grbl rail: a board without DTR reset answers after a soft reset", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.no_banner = true;
    Rig rig(f);
    rig.rail.init();
    CHECK(rig.logged("sending a soft reset"));
    rig.rail.move_to(120.0);
    CHECK(rig.sim.machine_position_mm() == Approx(-120.0));
}

TEST_CASE("grbl rail: a controller that never answers fails init in bounded time", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.dead = true;
    Rig rig(f);
    const auto t0 = std::chrono::steady_clock::now();
    try {
        rig.rail.init();
        FAIL("init succeeded without a controller answering");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::Protocol);
        CHECK_THAT(e.what(), Contains("no GRBL banner") && Contains("nor after a soft reset"));
    }
    // Two banner waits of 0.6 s, nothing longer.
    CHECK(std::chrono::steady_clock::now() - t0 < std::chrono::seconds(3));
}

TEST_CASE("grbl rail: error:20 to every line fails init with GRBL's reason", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.error_every_line = true;
    Rig rig(f);
    try {
        rig.rail.init();
        FAIL("init accepted a controller that rejects every line");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::Rejected);
        CHECK_THAT(e.what(), Contains("'$$' answered error:20") && Contains("unsupported or invalid G-code"));
        CHECK_THAT(e.what(), Contains(rig.sim.slave_path()));
    }
}

TEST_CASE("grbl rail: garbage between replies does not disturb a scan", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.garbage_every_n_lines = 2;
    Rig rig(f);
    rig.rail.init();
    for (const double t : {60.0, 120.0, 180.0, 0.0}) {
        rig.rail.move_to(t);
        CHECK(rig.sim.machine_position_mm() == Approx(machine_of(t)));
    }
}

TEST_CASE("grbl rail: one alarm mid-move is recovered by reset, re-home and retry", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.alarm_on_move = 2;
    Rig rig(f);
    rig.rail.init();
    rig.rail.move_to(60.0);
    rig.rail.move_to(120.0); // ALARM:1 half way, then recovered
    CHECK(rig.sim.machine_position_mm() == Approx(-120.0));
    CHECK(rig.sim.homings() == 2);
    CHECK(rig.logged("ALARM:1"));
    CHECK(rig.logged("recovering"));
    CHECK(rig.rail.status().state == "Idle");
}

TEST_CASE("grbl rail: alarms that come back fail the move and leave the rail stopped", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.alarm_on_move = 1;
    f.alarm_every_move = true;
    Rig rig(f);
    rig.rail.init();
    try {
        rig.rail.move_to(300.0);
        FAIL("a move through repeated alarms succeeded");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::Alarm);
        CHECK_THAT(e.what(), Contains("ALARM:1") && Contains("hard limit"));
    }
    CHECK(rig.sim.state_name() != "Run");
    CHECK(std::abs(rig.sim.machine_position_mm()) < 300.0);
}

TEST_CASE("grbl rail: a controller that hangs mid-move times out, is reset and the move retried", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.hang_on_move = 1;
    Rig rig(f);
    rig.rail.init();
    rig.rail.move_to(60.0);
    CHECK(rig.logged("no ok for 'G4 P0' in time"));
    CHECK(rig.sim.machine_position_mm() == Approx(-60.0));
}

TEST_CASE("grbl rail: a feed hold mid-move (door switch) is recovered", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.hold_on_move = 1;
    Rig rig(f);
    rig.rail.init();
    rig.rail.move_to(60.0);
    CHECK(rig.logged("last state Hold"));
    CHECK(rig.sim.machine_position_mm() == Approx(-60.0));
}

TEST_CASE("grbl rail: power lost mid-move fails the move as a disconnect", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.close_on_move = 1;
    Rig rig(f);
    rig.rail.init();
    try {
        rig.rail.move_to(120.0);
        FAIL("a move with the line gone succeeded");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::Disconnected);
        CHECK_THAT(e.what(), Contains("hung up") || Contains("cannot open"));
    }
    CHECK(rig.sim.line_closed());
}

TEST_CASE("grbl rail: a position off target fails with where it stopped", "[rail][pty][fault]") {
    GrblSimFaults f;
    f.off_target_mm = 0.5;
    Rig rig(f);
    rig.rail.init();
    try {
        rig.rail.move_to(60.0);
        FAIL("an off-target stop passed");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::OffTarget);
        CHECK_THAT(e.what(), Contains("at 59.500 mm, sent to 60.000 mm"));
    }
}

TEST_CASE("grbl rail: a soft-limit alarm (travel set short in GRBL) fails with the reason", "[rail][pty][fault]") {
    Rig rig({}, {}, [](GrblSim::Options& s) { s.travel_mm = 500.0; });
    rig.rail.init();
    bool warned = false;
    for (const auto& w : rig.rail.warnings())
        warned = warned || w.find("$131 (max travel, mm) is 500.000") != std::string::npos;
    CHECK(warned);
    rig.rail.move_to(400.0);
    try {
        rig.rail.move_to(800.0);
        FAIL("a move past GRBL's travel succeeded");
    } catch (const RailError& e) {
        CHECK(e.kind() == RailError::Kind::Alarm);
        CHECK_THAT(e.what(), Contains("ALARM:2") && Contains("soft limit"));
    }
}

TEST_CASE("grbl rail: a locked controller with homing off is unlocked only when allowed", "[rail][pty][fault]") {
    {
        Rig rig({}, [](RailOptions& o) { o.homing = false; });
        try {
            rig.rail.init();
            FAIL("init went on with the controller locked");
        } catch (const RailError& e) {
            CHECK(e.kind() == RailError::Kind::Alarm);
            CHECK_THAT(e.what(), Contains("does not allow '$X'"));
        }
        CHECK(rig.sim.homings() == 0);
    }
    Rig rig({}, [](RailOptions& o) {
        o.homing = false;
        o.allow_unlock = true;
    });
    rig.rail.init();
    CHECK(rig.logged("unlocking with $X"));
    bool warned = false;
    for (const auto& w : rig.rail.warnings())
        warned = warned || w.find("$22 (homing cycle enabled)") != std::string::npos;
    CHECK(warned);
    rig.rail.move_to(60.0);
    CHECK(rig.sim.machine_position_mm() == Approx(-60.0));
}

TEST_CASE("grbl rail: the configured settings are written when asked", "[rail][pty]") {
    Rig rig({}, [](RailOptions& o) {
        o.write_settings = true;
        o.steps_per_mm = 40.0;
    });
    rig.rail.init();
    CHECK(rig.rail.settings().at(101) == 40.0);
    CHECK(rig.logged("$101 (steps per mm) is 80.000, the config wants 40.000; written"));
    CHECK(rig.rail.warnings().empty());
}

TEST_CASE("grbl rail: a second driver is refused while one holds the line, and reopening works", "[rail][pty]") {
    GrblSim sim(fast_grbl_sim());
    const RailOptions o = fast_rail_options(sim);
    {
        GrblRail first(pty_opener(o.port), o);
        first.init();
        GrblRail second(pty_opener(o.port), o);
        CHECK_THROWS_WITH(second.init(), Contains("in use"));
        first.move_to(60.0);
    }
    GrblRail again(pty_opener(o.port), o); // the DTR reset on reopen gives a new banner
    again.init();
    again.move_to(120.0);
    CHECK(sim.machine_position_mm() == Approx(-120.0));
}
