// The ray-marched renderer (ray_marcher.h). Hand-written: no library
// renders an analytic height field with a stereo camera's failures.
#include "capwatch/sim/ray_marcher.h"

#include "capwatch/sim/noise.h"
#include "capwatch/sim/rasterizer.h" // surface_code(): the frames' shared vocabulary, not its rendering

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

namespace capwatch::sim {

namespace {

constexpr double kRad = 3.14159265358979323846 / 180.0;
constexpr double kMarginMm = 50.0; // of floor around the bins' bounds

// Camera-from-nadir rotation: the camera frame (x along the image's rows,
// y down its columns, z along the optical axis) of a nadir-looking rig is
// bed (x, y, down); roll turns about bed y, pitch about bed x, yaw about the
// optical axis, applied roll first.
cv::Matx33d camera_from_nadir(double roll_deg, double pitch_deg, double yaw_deg) {
    const double r = roll_deg * kRad, p = pitch_deg * kRad, w = yaw_deg * kRad;
    const cv::Matx33d about_y(std::cos(r), 0, -std::sin(r), 0, 1, 0, std::sin(r), 0, std::cos(r));
    const cv::Matx33d about_x(1, 0, 0, 0, std::cos(p), -std::sin(p), 0, std::sin(p), std::cos(p));
    const cv::Matx33d about_z(std::cos(w), -std::sin(w), 0, std::sin(w), std::cos(w), 0, 0, 0, 1);
    return about_z * about_x * about_y;
}

} // namespace

RayMarcher::RayMarcher(const BedModel& model, const BedState& state) : m_model(model) {
    double x0 = 0, x1 = 0, y0 = 0, y1 = 0;
    bool first = true;
    for (const Bin& b : model.bins()) {
        x0 = first ? b.x0 : std::min(x0, b.x0);
        x1 = first ? b.x1 : std::max(x1, b.x1);
        y0 = first ? b.y0 : std::min(y0, b.y0);
        y1 = first ? b.y1 : std::max(y1, b.y1);
        first = false;
    }
    m_x0 = x0 - kMarginMm;
    m_y0 = y0 - kMarginMm;
    m_cols = static_cast<int>(std::ceil((x1 - x0 + 2 * kMarginMm) / m_cell_mm));
    m_rows = static_cast<int>(std::ceil((y1 - y0 + 2 * kMarginMm) / m_cell_mm));
    int top_id = 0;
    for (const CapState& c : state.caps)
        top_id = std::max(top_id, c.id);
    m_albedo_of_id.assign(static_cast<size_t>(top_id) + 1, cv::Vec3f(0, 0, 0));
    m_edge_of_id.assign(static_cast<size_t>(top_id) + 1, 0.0);
    for (const CapState& c : state.caps) {
        m_albedo_of_id[static_cast<size_t>(c.id)] = c.albedo;
        m_edge_of_id[static_cast<size_t>(c.id)] = c.edge_mm;
    }
    m_caps_in_cell.assign(static_cast<size_t>(m_cols) * static_cast<size_t>(m_rows), {});
    cv::Mat1f highest(m_rows, m_cols, static_cast<float>(-model.scenario().floor_below_casing_mm));
    for (const CapState& c : state.caps) {
        const double reach = c.radius_mm() * (1.0 + c.elongation) + 0.5;
        const int c0 = std::max(0, static_cast<int>((c.x_mm - reach - m_x0) / m_cell_mm));
        const int c1 = std::min(m_cols - 1, static_cast<int>((c.x_mm + reach - m_x0) / m_cell_mm));
        const int r0 = std::max(0, static_cast<int>((c.y_mm - reach - m_y0) / m_cell_mm));
        const int r1 = std::min(m_rows - 1, static_cast<int>((c.y_mm + reach - m_y0) / m_cell_mm));
        for (int r = r0; r <= r1; ++r)
            for (int cc = c0; cc <= c1; ++cc) {
                m_caps_in_cell[static_cast<size_t>(r) * static_cast<size_t>(m_cols) + static_cast<size_t>(cc)]
                    .push_back(c);
                highest(r, cc) = std::max(highest(r, cc), static_cast<float>(c.top_mm));
            }
    }
    // The ground's highest point in each cell, sampled finer than its 1 mm
    // relief grid, plus a margin for what falls between samples.
    constexpr int kSamples = 9;
    for (int r = 0; r < m_rows; ++r)
        for (int c = 0; c < m_cols; ++c)
            for (int i = 0; i < kSamples; ++i)
                for (int j = 0; j < kSamples; ++j) {
                    const double x = m_x0 + (c + j / (kSamples - 1.0)) * m_cell_mm;
                    const double y = m_y0 + (r + i / (kSamples - 1.0)) * m_cell_mm;
                    highest(r, c) = std::max(highest(r, c), static_cast<float>(model.ground_height(x, y) + 0.3));
                }
    // Within one cell's travel of a cell, nothing stands higher.
    cv::dilate(highest, m_bound, cv::Mat::ones(3, 3, CV_8U));
}

bool RayMarcher::cell_at(double x, double y, int& col, int& row) const {
    col = static_cast<int>(std::floor((x - m_x0) / m_cell_mm));
    row = static_cast<int>(std::floor((y - m_y0) / m_cell_mm));
    return col >= 0 && row >= 0 && col < m_cols && row < m_rows;
}

double RayMarcher::height(double x, double y, int* cap_id) const {
    int c = 0, r = 0;
    if (!cell_at(x, y, c, r))
        return m_model.surface_height(std::span<const CapState>(), x, y, cap_id);
    return m_model.surface_height(m_caps_in_cell[static_cast<size_t>(r) * static_cast<size_t>(m_cols) + static_cast<size_t>(c)],
                                  x, y, cap_id);
}

double RayMarcher::bound_at(double x, double y) const {
    int c = 0, r = 0;
    if (!cell_at(x, y, c, r))
        return -m_model.scenario().floor_below_casing_mm + 0.3;
    return m_bound(r, c);
}

double RayMarcher::march(const cv::Vec3d& eye, const cv::Vec3d& dir) const {
    const double down = -dir[2], across = std::hypot(dir[0], dir[1]);
    if (!(down > 0))
        return std::numeric_limits<double>::infinity();
    const double floor_h = -m_model.scenario().floor_below_casing_mm;
    // Free flight while the bound says no surface can be near; small steps
    // (0.2 mm, or half the clearance, at most 1 mm across) near it; then
    // bisection between the last point above the surface and the first
    // below it.
    double t = 0.0, above = 0.0;
    for (int iter = 0; iter < 20000; ++iter) {
        const cv::Vec3d p = eye + t * dir;
        if (p[2] < floor_h - 1.0)
            return std::numeric_limits<double>::infinity();
        const double bound = bound_at(p[0], p[1]);
        if (p[2] > bound) {
            above = t;
            double dt = (p[2] - bound) / down + 1e-3;
            if (across > 0)
                dt = std::min(dt, m_cell_mm / across);
            t += dt;
            continue;
        }
        const double h = height(p[0], p[1]);
        if (p[2] <= h) {
            double lo = above, hi = t;
            for (int k = 0; k < 24; ++k) {
                const double mid = 0.5 * (lo + hi);
                const cv::Vec3d q = eye + mid * dir;
                (q[2] <= height(q[0], q[1]) ? hi : lo) = mid;
            }
            return hi;
        }
        above = t;
        const double speed = std::max(down, across);
        double dt = std::max(0.2 / speed, 0.5 * (p[2] - h) / down);
        if (across > 0)
            dt = std::min(dt, 1.0 / across);
        t += dt;
    }
    return std::numeric_limits<double>::infinity();
}

RenderedFrame RayMarcher::render(const SimCamera& reported, cv::Point2d camera_pos_mm, uint64_t frame_seed) const {
    const BedScenario& sc = m_model.scenario();
    const BedScenario::Rig& rig = sc.rig;
    SimCamera c = reported;
    c.height_mm += rig.height_error_mm; // the rig as it is
    const cv::Matx33d to_bed = camera_from_nadir(rig.roll_deg, rig.pitch_deg, rig.yaw_deg).t();
    const cv::Vec3d eye(camera_pos_mm.x, camera_pos_mm.y, c.height_mm);
    // The second camera, one baseline along the camera's own x.
    const cv::Vec3d across_dir = to_bed * cv::Vec3d(1, 0, 0);
    const cv::Vec3d eye_right = eye + c.baseline_mm * cv::Vec3d(across_dir[0], across_dir[1], -across_dir[2]);

    RenderedFrame f;
    f.true_z = cv::Mat1f(c.height, c.width, std::numeric_limits<float>::infinity());
    f.surface = cv::Mat1i::zeros(c.height, c.width);
    cv::Mat3f lin(c.height, c.width, cv::Vec3f(0, 0, 0));
    cv::Mat1b hidden_right(c.height, c.width, uint8_t{0});
    const double r2max = c.cx * c.cx + c.cy * c.cy;
    for (int v = 0; v < c.height; ++v)
        for (int u = 0; u < c.width; ++u) {
            const cv::Vec3d n = to_bed * cv::Vec3d((u - c.cx) / c.fx, (v - c.cy) / c.fy, 1.0);
            const cv::Vec3d dir(n[0], n[1], -n[2]); // bed x, y, height
            const double t = march(eye, dir);
            if (!std::isfinite(t))
                continue;
            const cv::Vec3d p = eye + t * dir;
            int id = 0;
            height(p[0], p[1], &id);
            f.true_z(v, u) = static_cast<float>(t); // the optical axis component of a ray with unit z
            const bool casing = m_model.on_casing(p[0], p[1]), rim = !casing && m_model.on_rim(p[0], p[1]);
            const bool side = id > 0 && p[2] < m_edge_of_id[static_cast<size_t>(id)] - 0.05;
            f.surface(v, u) = side      ? surface_code(SurfaceKind::CapSide, id)
                              : id > 0 ? surface_code(SurfaceKind::CapTop, id)
                              : casing ? surface_code(SurfaceKind::Casing)
                              : rim    ? surface_code(SurfaceKind::Rim)
                                       : surface_code(SurfaceKind::Floor);
            // Shading: the panel beside the lens, Lambert, and the lens's vignetting.
            constexpr double e = 0.3;
            const double gx = (height(p[0] + e, p[1]) - height(p[0] - e, p[1])) / (2 * e);
            const double gy = (height(p[0], p[1] + e) - height(p[0], p[1] - e)) / (2 * e);
            cv::Vec3d normal(-gx, -gy, 1.0);
            normal /= cv::norm(normal);
            cv::Vec3d to_light = eye - p;
            to_light /= cv::norm(to_light);
            cv::Vec3f albedo(0.12f, 0.12f, 0.12f); // the shelf under the bins
            if (id > 0) {
                albedo = m_albedo_of_id[static_cast<size_t>(id)];
            } else if (casing) {
                albedo = m_model.casing_albedo(p[0], p[1]);
            } else if (rim) {
                albedo = cv::Vec3f(0.30f, 0.36f, 0.42f); // weathered board
            }
            const double r2 = ((u - c.cx) * (u - c.cx) + (v - c.cy) * (v - c.cy)) / r2max;
            const double light = (0.12 + 0.88 * std::max(0.0, normal.dot(to_light))) * (1.0 - 0.2 * r2);
            lin(v, u) = albedo * static_cast<float>(light);
            // Stereo has no depth where the second camera does not see the point.
            const cv::Vec3d to_p = p - eye_right;
            const double reach = march(eye_right, to_p);
            if (!(reach >= 1.0 - 0.3 / cv::norm(to_p)))
                hidden_right(v, u) = 1;
        }
    cv::GaussianBlur(lin, lin, cv::Size(0, 0), 0.6);
    cv::RNG rng(mix64(frame_seed, 0x5A7C));
    cv::Mat3f sensor(c.height, c.width);
    rng.fill(sensor, cv::RNG::NORMAL, 0.0, sc.image_noise_dn / 255.0);
    lin += sensor;
    lin.convertTo(f.rgb, CV_8UC3, 255.0);

    // Depth: Z^2 noise, correlated over the matcher's block (~5 px).
    cv::Mat1f field(c.height, c.width);
    rng.fill(field, cv::RNG::NORMAL, 0.0, 1.0);
    const double blur_px = 1.5;
    cv::GaussianBlur(field, field, cv::Size(0, 0), blur_px);
    field *= static_cast<float>(std::sqrt(4.0 * 3.14159265358979) * blur_px);
    const double sigma_per_z2 = sc.depth_noise_scale * c.disparity_sigma_px / (c.fx * c.baseline_mm);
    f.depth = cv::Mat(c.height, c.width, CV_16UC1, cv::Scalar(0));
    for (int v = 0; v < c.height; ++v)
        for (int u = 0; u < c.width; ++u) {
            const double z = f.true_z(v, u);
            if (!std::isfinite(z) || hidden_right(v, u) || u - c.fx * c.baseline_mm / z < 0)
                continue;
            const double noisy = (1.0 + rig.depth_scale_error) * (z + sigma_per_z2 * z * z * field(v, u)) +
                                 rig.depth_offset_mm;
            f.depth.at<uint16_t>(v, u) = cv::saturate_cast<uint16_t>(std::lround(noisy / c.depth_unit_mm));
        }
    return f;
}

} // namespace capwatch::sim
