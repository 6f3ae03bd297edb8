#pragma once
// The configured devices, built from the config through the drivers'
// name -> factory tables, with what the simulated and replayed backends need
// (the simulated bed and its clock, the capture set being replayed).

#include "capwatch/daemon/common/config.h"
#include "capwatch/drivers/camera.h"
#include "capwatch/drivers/gpio.h"
#include "capwatch/drivers/rail.h"

#include <memory>
#include <string>
#include <utility>
#include <vector>

namespace capwatch::app {

class Hardware {
public:
    // Creates (does not open) the rail, camera and light of `config`.
    // Unknown backends throw std::invalid_argument listing the known ones;
    // a missing GPIO chip or line throws naming both.
    explicit Hardware(const Config& config, drivers::RailLog rail_log = {});
    ~Hardware();
    Hardware(const Hardware&) = delete;
    Hardware& operator=(const Hardware&) = delete;

    drivers::Rail& rail() { return *m_rail; }
    drivers::Camera& camera() { return *m_camera; }
    drivers::Light& light() { return *m_light; }

    // The first asserted switch ("door open (gpiochip0 line 12)"), or empty.
    std::string asserted_switch();

    // The simulated bed's scan number and time move on once per scan.
    void begin_scan(int scan_index, double bed_time_h);

private:
    struct World;
    std::unique_ptr<World> m_world;
    std::unique_ptr<drivers::Rail> m_rail;
    std::unique_ptr<drivers::Camera> m_camera;
    std::unique_ptr<drivers::Light> m_light;
    std::unique_ptr<drivers::GpioProvider> m_gpio;
    std::vector<std::pair<std::string, drivers::SwitchInput>> m_switches;
};

} // namespace capwatch::app
