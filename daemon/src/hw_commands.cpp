// Bring-up commands: drive one device from the command line, with the
// config the daemon will use, and say plainly what it did.
#include "capwatch/daemon/commands.h"
#include "capwatch/daemon/convert.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <cstdio>
#include <thread>

namespace capwatch::app {

namespace {

void print_status(drivers::Rail& rail) {
    const drivers::RailStatus s = rail.status();
    std::printf("rail: %s at %.3f mm%s%s\n", s.state.c_str(), s.position_mm, s.homed ? ", homed" : "",
                s.state == "Alarm" ? " (locked: `capwatch rail home` homes and unlocks it)" : "");
}

} // namespace

int run_rail(const Config& config, const RailCommand& command) {
    const auto rail = drivers::make_rail(config.rail.backend, to_drivers(config.rail),
                                         [](const std::string& line) { spdlog::info("{}", line); });
    // `status` only looks: no homing, no unlocking.
    rail->init(command.action != "status");
    std::printf("rail: %s\n", rail->describe().c_str());
    for (const std::string& w : rail->warnings())
        std::printf("rail: warning: %s\n", w.c_str());
    if (command.action == "home") {
        rail->home();
    } else if (command.action == "move") {
        rail->move_to(command.mm);
    } else if (command.action == "scan") {
        const auto t0 = std::chrono::steady_clock::now();
        for (int i = 0; i < config.rail.stops; ++i) {
            rail->move_to(config.rail.stop_mm(i));
            std::this_thread::sleep_for(std::chrono::duration<double>(config.rail.settle_s));
            std::printf("rail: stop %2d at %.1f mm\n", i, config.rail.stop_mm(i));
        }
        rail->move_to(config.rail.park_mm);
        std::printf("rail: %d stops and park in %.1f s\n", config.rail.stops,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    print_status(*rail);
    return 0;
}

} // namespace capwatch::app
