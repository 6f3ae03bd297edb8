#include "capwatch/daemon/common/sim_scan.h"

#include "capwatch/daemon/common/convert.h"
#include "capwatch/sim/ground_truth.h"
#include "capwatch/sim/noise.h"
#include "capwatch/sim/ray_marcher.h"

#include <atomic>
#include <cmath>
#include <exception>
#include <mutex>
#include <optional>
#include <thread>

namespace capwatch::app {

void parallel_for(int count, int threads, const std::function<void(int)>& job) {
    if (threads <= 0)
        threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
    threads = std::min(threads, count);
    if (threads <= 1) {
        for (int i = 0; i < count; ++i)
            job(i);
        return;
    }
    std::atomic<int> next{0};
    std::exception_ptr failure;
    std::mutex failure_mutex;
    std::vector<std::thread> pool;
    for (int t = 0; t < threads; ++t)
        pool.emplace_back([&] {
            for (int i = next++; i < count; i = next++) {
                try {
                    job(i);
                } catch (...) {
                    const std::lock_guard lock(failure_mutex);
                    if (!failure)
                        failure = std::current_exception();
                }
            }
        });
    for (auto& th : pool)
        th.join();
    if (failure)
        std::rethrow_exception(failure);
}

ScanSimulator::ScanSimulator(const Config& config, const sim::BedScenario& scenario)
    : m_config(config), m_model(std::make_unique<sim::BedModel>(scenario)),
      m_renderer(std::make_unique<sim::BedRenderer>(*m_model, to_sim(config.camera))) {
    if (config.simulator.depth == "stereo") {
        // The factory calibration of a perfect pair: the rendered eyes are
        // already rectified.
        const CameraConfig& c = config.camera;
        drivers::ZedCalibration cal;
        cal.left = {c.fx, c.fy, c.cx, c.cy};
        cal.right = cal.left;
        cal.baseline_mm = c.baseline_mm;
        // The zed backend's own settings, as config gives them.
        m_stereo = std::make_shared<const drivers::StereoDepth>(cal, cv::Size(c.width, c.height), to_drivers(c).stereo);
    }
}

SimulatedScan ScanSimulator::scan(int scan_index, double time_h, int threads) const {
    SimulatedScan s;
    s.scan_index = scan_index;
    s.time_h = time_h;
    s.state = m_model->state_at(time_h);
    const sim::SimScene scene = m_renderer->prepare(s.state, scan_index);
    std::optional<sim::RayMarcher> marcher;
    if (m_config.simulator.renderer == "raymarch")
        marcher.emplace(*m_model, s.state);
    const sim::SimCamera camera = to_sim(m_config.camera);
    const auto render = [&](cv::Point2d at, uint64_t seed) {
        return marcher ? marcher->render(camera, at, seed) : m_renderer->render(scene, at, seed);
    };
    const RailConfig& rail = m_config.rail;
    s.frames.resize(static_cast<size_t>(rail.stops));
    parallel_for(rail.stops, threads, [&](int i) {
        SimulatedFrame& f = s.frames[static_cast<size_t>(i)];
        f.rail_mm = rail.stop_mm(i);
        f.true_position_mm = m_model->true_camera_position(f.rail_mm, scan_index);
        const uint64_t seed = sim::mix64(m_model->scenario().seed,
                                         sim::mix64(static_cast<uint64_t>(scan_index), static_cast<uint64_t>(i)));
        f.image = render(f.true_position_mm, seed);
        if (m_stereo) {
            const sim::RenderedFrame right =
                render({f.true_position_mm.x + m_renderer->camera().baseline_mm, f.true_position_mm.y}, ~seed);
            cv::Mat sbs;
            cv::hconcat(f.image.rgb, right.rgb, sbs);
            const drivers::StereoDepth::Result r = m_stereo->compute(sbs);
            // The rig's depth error, as the synthetic depth has it (NaN stays NaN).
            const sim::BedScenario::Rig& rig = m_model->scenario().rig;
            const cv::Mat1f reported = r.depth_mm * (1.0 + rig.depth_scale_error) + rig.depth_offset_mm;
            f.image.depth = drivers::depth_image(reported, m_config.camera.depth_unit_mm);
        }
    });
    return s;
}

storage::GroundTruth ScanSimulator::ground_truth(const SimulatedScan& scan, double previous_time_h) const {
    storage::GroundTruth gt;
    sim::TopRaster r;
    r.x0_mm = m_config.bed.x_min_mm;
    r.y0_mm = m_config.bed.y_min_mm;
    r.mm_per_px = 1.0;
    r.width = static_cast<int>(std::ceil(m_config.bed.x_max_mm - m_config.bed.x_min_mm));
    r.height = static_cast<int>(std::ceil(m_config.bed.y_max_mm - m_config.bed.y_min_mm));
    gt.raster = {r.x0_mm, r.y0_mm, 1.0, 1.0};
    gt.labels = sim::render_top_view(*m_model, scan.state, r).labels;
    for (const sim::CapState& c : scan.state.caps)
        gt.mushrooms.push_back({c.id, c.x_mm, c.y_mm, c.diameter_mm, c.top_mm});
    if (!std::isnan(previous_time_h))
        gt.harvested_ids = m_model->harvested_between(previous_time_h, scan.time_h);
    return gt;
}

} // namespace capwatch::app
