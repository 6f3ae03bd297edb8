#include "capwatch/daemon/common/hardware.h"

#include "capwatch/daemon/common/convert.h"
#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/renderer.h"
#include "capwatch/storage/capture_set.h"

#include <cmath>

namespace capwatch::app {

// What the sim and replay backends draw on.
struct Hardware::World {
    std::unique_ptr<sim::BedModel> model;
    int scan_index = 1;
    double bed_time_h = 0;
    // Replay: the capture set, the scan being replayed and its next frame.
    std::optional<storage::CaptureSet> set;
    std::vector<std::string> scan_ids;
    size_t scan = 0;
    std::optional<storage::ScanInfo> info;

    std::optional<drivers::RecordedFrame> replay(double rail_mm) {
        for (int pass = 0; pass < 2 && scan < scan_ids.size(); ++pass) {
            if (!info)
                info = set->read_scan(scan_ids[scan]);
            for (size_t i = 0; i < info->frames.size(); ++i)
                if (std::abs(info->frames[i].rail_mm - rail_mm) < 0.5) {
                    storage::FrameImages f = set->load_frame(*info, i);
                    if (i + 1 == info->frames.size()) { // the last stop: the next grab is the next scan's
                        ++scan;
                        info.reset();
                    }
                    return drivers::RecordedFrame{std::move(f.rgb), std::move(f.depth), set->info().camera.depth_unit_mm};
                }
            ++scan; // not in this scan: the rail started the next
            info.reset();
        }
        return std::nullopt;
    }
};

Hardware::Hardware(const Config& config, drivers::RailLog rail_log) : m_world(std::make_unique<World>()) {
    m_rail = drivers::make_rail(config.rail.backend, to_drivers(config.rail), std::move(rail_log));
    drivers::CameraOptions camera = to_drivers(config.camera);
    World* world = m_world.get();
    if (config.camera.backend == "sim") {
        m_world->model = std::make_unique<sim::BedModel>(scenario_of(config.simulator));
        m_world->bed_time_h = config.simulator.start_h;
        camera.sim_model = m_world->model.get();
        camera.sim_camera = std::make_shared<sim::SimCamera>(to_sim(config.camera));
        camera.sim_bed_time_h = [world] { return world->bed_time_h; };
        camera.sim_scan_index = [world] { return world->scan_index; };
        camera.sim_stall_grab = config.simulator.stall_grab;
        camera.sim_stall_s = config.simulator.stall_s;
    } else if (config.camera.backend == "replay") {
        m_world->set = storage::CaptureSet::open(config.camera.replay_set);
        m_world->scan_ids = m_world->set->scan_ids();
        camera.replay_source = [world](double rail_mm) { return world->replay(rail_mm); };
    }
    m_camera = drivers::make_camera(config.camera.backend, camera);
    m_light = drivers::make_light(config.light.backend, to_drivers(config.light));
    // Requested now, so a missing chip or line stops the start with both named.
    if (!config.switches.empty())
        m_gpio = drivers::libgpiod_provider();
    for (const SwitchConfig& s : config.switches)
        m_switches.emplace_back(s.name, drivers::SwitchInput(*m_gpio, {s.chip, s.line, s.active_low, "capwatch"}));
}

std::string Hardware::asserted_switch() {
    for (auto& [name, input] : m_switches)
        if (input.asserted())
            return name + " (" + input.describe() + ")";
    return {};
}

Hardware::~Hardware() = default;

void Hardware::begin_scan(int scan_index, double bed_time_h) {
    m_world->scan_index = scan_index;
    m_world->bed_time_h = bed_time_h;
}

} // namespace capwatch::app
