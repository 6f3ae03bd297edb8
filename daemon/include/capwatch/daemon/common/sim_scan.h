#pragma once
// One scan of the simulated rig: the rail stops where the config says, the
// camera renders the bed from where the carriage really is (the rail's
// imperfection included), and the ground truth of that instant.
//
// Depth is the renderer's stereo-like model (simulator.depth: synthetic),
// or the ZED backend's own stereo path (stereo): the right eye is rendered
// one baseline along bed x and drivers::StereoDepth matches the pair, as
// capwatchd does with a real ZED.

#include "capwatch/daemon/common/config.h"
#include "capwatch/drivers/zed_camera.h"
#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/renderer.h"
#include "capwatch/storage/capture_set.h"

#include <functional>
#include <memory>
#include <vector>

namespace capwatch::app {

struct SimulatedFrame {
    sim::RenderedFrame image;
    double rail_mm = 0;                // what the controller reports
    cv::Point2d true_position_mm;      // where the optical centre was
};

struct SimulatedScan {
    int scan_index = 0;
    double time_h = 0;
    sim::BedState state;
    std::vector<SimulatedFrame> frames;
};

class ScanSimulator {
public:
    ScanSimulator(const Config& config, const sim::BedScenario& scenario);

    // Renders every stop; `threads` <= 0 uses the machine's cores.
    SimulatedScan scan(int scan_index, double time_h, int threads) const;
    // Ground truth per capture-format.md on the bed region at 1 mm/px;
    // `previous_time_h` (NaN for the first scan) decides harvested_ids.
    storage::GroundTruth ground_truth(const SimulatedScan& scan, double previous_time_h) const;

    const sim::BedModel& model() const { return *m_model; }
    const Config& config() const { return m_config; }

private:
    Config m_config;
    std::unique_ptr<sim::BedModel> m_model;
    std::unique_ptr<sim::BedRenderer> m_renderer;
    std::shared_ptr<const drivers::StereoDepth> m_stereo; // simulator.depth: stereo
};

// Runs `count` jobs on up to `threads` threads (<= 0: hardware concurrency).
void parallel_for(int count, int threads, const std::function<void(int)>& job);

} // namespace capwatch::app
