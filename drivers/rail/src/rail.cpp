#include "capwatch/drivers/backends.h"
#include "capwatch/drivers/grbl_rail.h"
#include "capwatch/drivers/grbl_sim.h"
#include "capwatch/drivers/rail.h"
#include "capwatch/drivers/usb.h"

#include <algorithm>
#include <utility>

namespace capwatch::drivers {

namespace {

GrblRail::StreamOpener serial_opener(RailOptions options) {
    return [options] {
        std::string port = options.port;
        if (port == "auto") {
            const UsbScan scan = scan_usb();
            port = find_rail_tty(scan, parse_usb_match(options.usb_id)).value_or("");
            if (port.empty())
                throw SerialError("rail port auto: no GRBL controller (Arduino or CH340/FTDI serial) found on USB" +
                                      (scan.error.empty() ? std::string() : " (" + scan.error + ")"),
                                  true);
        }
        return std::make_unique<SerialPort>(SerialPort::open(port, options.baud));
    };
}

// The simulated rail: the real GRBL driver over a pseudo-terminal to a
// simulated GRBL, so whatever runs on the simulator runs the protocol code.
class SimRail final : public Rail {
public:
    SimRail(const RailOptions& options, RailLog log) : m_sim(sim_options(options)) {
        RailOptions o = options;
        o.port = m_sim.slave_path();
        m_rail = std::make_unique<GrblRail>(serial_opener(o), o, std::move(log));
    }
    void init(bool ready) override { m_rail->init(ready); }
    void home() override { m_rail->home(); }
    void move_to(double rail_mm) override { m_rail->move_to(rail_mm); }
    RailStatus status() override { return m_rail->status(); }
    void stop() noexcept override { m_rail->stop(); }
    std::string describe() const override { return "simulated " + m_rail->describe(); }
    std::vector<std::string> warnings() const override { return m_rail->warnings(); }

private:
    static GrblSim::Options sim_options(const RailOptions& o) {
        GrblSim::Options s;
        s.axis = o.axis;
        s.travel_mm = o.travel_mm;
        s.steps_per_mm = o.steps_per_mm;
        s.max_rate_mm_per_min = std::max(o.feed_mm_per_min, 1000.0);
        s.accel_mm_per_s2 = o.accel_mm_per_s2;
        s.homing = o.homing;
        s.speedup = o.sim_speedup;
        s.faults.garbage_every_n_lines = o.sim_garbage_every_n_lines;
        s.faults.alarm_on_move = o.sim_alarm_on_move;
        return s;
    }
    GrblSim m_sim; // declared first: outlives the driver that talks to it
    std::unique_ptr<GrblRail> m_rail;
};

using Factory = std::unique_ptr<Rail> (*)(const RailOptions&, RailLog);

const std::pair<const char*, Factory> kBackends[] = {
    {"grbl", [](const RailOptions& o, RailLog log) -> std::unique_ptr<Rail> {
         return std::make_unique<GrblRail>(serial_opener(o), o, std::move(log));
     }},
    {"sim", [](const RailOptions& o, RailLog log) -> std::unique_ptr<Rail> {
         return std::make_unique<SimRail>(o, std::move(log));
     }},
};

} // namespace

std::vector<std::string> rail_backends() {
    std::vector<std::string> names;
    for (const auto& [name, factory] : kBackends)
        names.emplace_back(name);
    return names;
}

std::unique_ptr<Rail> make_rail(const std::string& backend, const RailOptions& options, RailLog log) {
    for (const auto& [name, factory] : kBackends)
        if (backend == name)
            return factory(options, std::move(log));
    unknown_backend("rail", backend, rail_backends());
}

} // namespace capwatch::drivers
