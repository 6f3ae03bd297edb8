#pragma once
// The simulated GRBL and the driver settings the rail and capture tests
// share: 40x real time, and timeouts short enough that a fault test ends in
// seconds.
#include "capwatch/drivers/grbl_rail.h"
#include "capwatch/drivers/grbl_sim.h"

#include <memory>
#include <string>

namespace capwatch::testing {

inline constexpr double kGrblSpeedup = 40.0; // simulated seconds per real second

inline drivers::GrblSim::Options fast_grbl_sim(drivers::GrblSimFaults faults = {}) {
    drivers::GrblSim::Options o;
    o.speedup = kGrblSpeedup;
    o.faults = faults;
    return o;
}

inline drivers::RailOptions fast_rail_options(const drivers::GrblSim& sim) {
    drivers::RailOptions o;
    o.port = sim.slave_path();
    o.banner_timeout_s = 0.6;
    o.reply_timeout_s = 0.5;
    o.status_poll_s = 0.02;
    o.homing_timeout_s = 5;
    return o;
}

inline drivers::GrblRail::StreamOpener pty_opener(const std::string& path) {
    return [path] { return std::make_unique<drivers::SerialPort>(drivers::SerialPort::open(path, 115200)); };
}

} // namespace capwatch::testing
