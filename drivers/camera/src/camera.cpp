#include "capwatch/drivers/camera.h"

#include "capwatch/drivers/backends.h"

#include "capwatch/drivers/zed_camera.h"
#include "capwatch/sim/bed_model.h"
#include "capwatch/sim/noise.h"
#include "capwatch/sim/renderer.h"

#include <opencv2/imgproc.hpp>

#include <cmath>
#include <cstdio>
#include <mutex>
#include <thread>

namespace capwatch::drivers {

void check_frame(const CameraFrame& f, int width, int height, const std::string& source) {
    if (f.bgr.empty() || f.bgr.type() != CV_8UC3)
        throw CameraError(CameraError::Kind::BadFrame, source + ": no colour image in the frame");
    if (f.bgr.cols != width || f.bgr.rows != height)
        throw CameraError(CameraError::Kind::BadFrame, source + ": frame is " + std::to_string(f.bgr.cols) + "x" +
                                                           std::to_string(f.bgr.rows) + ", expected " +
                                                           std::to_string(width) + "x" + std::to_string(height));
    if (f.depth.size() != f.bgr.size() || f.depth.type() != CV_16UC1)
        throw CameraError(CameraError::Kind::BadFrame, source + ": depth image missing or not the colour image's size");
    cv::Mat gray;
    cv::cvtColor(f.bgr, gray, cv::COLOR_BGR2GRAY);
    // A frame this dark is the panel off or the lens covered: nothing to see.
    const double level = cv::mean(gray)[0];
    if (level < 4.0) {
        char mean_text[32];
        std::snprintf(mean_text, sizeof mean_text, "%.1f", level);
        throw CameraError(CameraError::Kind::BadFrame, source + ": black frame (mean level " + mean_text +
                                                           "; light panel off or lens covered?)");
    }
}

namespace {

std::chrono::system_clock::time_point wall_now() { return std::chrono::system_clock::now(); }

class ReplayCamera final : public Camera {
public:
    explicit ReplayCamera(CameraOptions o) : m_opt(std::move(o)) {
        if (!m_opt.replay_source)
            throw CameraError(CameraError::Kind::Open, "camera replay: no capture set to replay");
    }
    void open() override {}
    FramePtr grab(double rail_mm, std::chrono::milliseconds) override {
        std::optional<RecordedFrame> r = m_opt.replay_source(rail_mm);
        if (!r)
            throw CameraError(CameraError::Kind::BadFrame,
                              "camera replay: no recorded frame at rail " + std::to_string(rail_mm) + " mm");
        auto f = std::make_shared<CameraFrame>();
        f->bgr = std::move(r->bgr);
        f->depth = std::move(r->depth);
        f->depth_unit_mm = r->depth_unit_mm;
        f->frame_id = ++m_frames;
        f->steady_time = std::chrono::steady_clock::now();
        f->wall_time = wall_now();
        f->camera_serial = "replay";
        return f;
    }
    std::string describe() const override { return "replayed capture set"; }

private:
    CameraOptions m_opt;
    uint64_t m_frames = 0;
};

class SimBedCamera final : public Camera {
public:
    explicit SimBedCamera(CameraOptions o) : m_opt(std::move(o)) {
        if (!m_opt.sim_model || !m_opt.sim_camera || !m_opt.sim_bed_time_h || !m_opt.sim_scan_index)
            throw CameraError(CameraError::Kind::Open, "camera sim: no simulated bed to render");
        m_renderer = std::make_unique<sim::BedRenderer>(*m_opt.sim_model, *m_opt.sim_camera);
    }
    void open() override {}
    FramePtr grab(double rail_mm, std::chrono::milliseconds timeout) override {
        if (++m_grabs == static_cast<uint64_t>(std::max(0, m_opt.sim_stall_grab)) && m_opt.sim_stall_s > 0) {
            const auto stall = std::chrono::duration<double>(m_opt.sim_stall_s);
            if (stall > timeout) {
                std::this_thread::sleep_for(timeout);
                throw CameraError(CameraError::Kind::Timeout, "camera sim: no frame within " +
                                                                  std::to_string(timeout.count()) + " ms (stall fault)");
            }
            std::this_thread::sleep_for(stall);
        }
        const int scan = m_opt.sim_scan_index();
        if (!m_scene || m_scene->scan_index != scan)
            m_scene = std::make_unique<sim::SimScene>(
                m_renderer->prepare(m_opt.sim_model->state_at(m_opt.sim_bed_time_h()), scan));
        const cv::Point2d at = m_opt.sim_model->true_camera_position(rail_mm, scan);
        const uint64_t seed = sim::mix64(m_opt.sim_model->scenario().seed,
                                         sim::mix64(static_cast<uint64_t>(scan), static_cast<uint64_t>(++m_frames)));
        sim::RenderedFrame r = m_renderer->render(*m_scene, at, seed);
        auto f = std::make_shared<CameraFrame>();
        f->bgr = std::move(r.rgb);
        f->depth = std::move(r.depth);
        f->depth_unit_mm = m_opt.sim_camera->depth_unit_mm;
        f->fx = m_opt.sim_camera->fx;
        f->fy = m_opt.sim_camera->fy;
        f->cx = m_opt.sim_camera->cx;
        f->cy = m_opt.sim_camera->cy;
        f->frame_id = m_frames;
        f->steady_time = std::chrono::steady_clock::now();
        f->wall_time = wall_now();
        f->camera_serial = "SIM";
        return f;
    }
    std::string describe() const override { return "simulated ZED Mini over the simulated bed"; }

private:
    CameraOptions m_opt;
    std::unique_ptr<sim::BedRenderer> m_renderer;
    std::unique_ptr<sim::SimScene> m_scene;
    uint64_t m_frames = 0;
    uint64_t m_grabs = 0;
};

using Factory = std::unique_ptr<Camera> (*)(const CameraOptions&);
const std::pair<const char*, Factory> kBackends[] = {
    {"zed", [](const CameraOptions& o) -> std::unique_ptr<Camera> { return std::make_unique<ZedCamera>(o); }},
    {"replay", [](const CameraOptions& o) -> std::unique_ptr<Camera> { return std::make_unique<ReplayCamera>(o); }},
    {"sim", [](const CameraOptions& o) -> std::unique_ptr<Camera> { return std::make_unique<SimBedCamera>(o); }},
};

} // namespace

std::vector<std::string> camera_backends() {
    std::vector<std::string> names;
    for (const auto& [name, factory] : kBackends)
        names.emplace_back(name);
    return names;
}

std::unique_ptr<Camera> make_camera(const std::string& backend, const CameraOptions& options) {
    for (const auto& [name, factory] : kBackends)
        if (backend == name)
            return factory(options);
    unknown_backend("camera", backend, camera_backends());
}

} // namespace capwatch::drivers
