#include "capwatch/sim/rasterizer.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace capwatch::sim {

void Mesh::update_bounds() {
    x_min = y_min = std::numeric_limits<float>::max();
    x_max = y_max = h_max = std::numeric_limits<float>::lowest();
    for (const auto& v : vertices) {
        x_min = std::min(x_min, v.x);
        x_max = std::max(x_max, v.x);
        y_min = std::min(y_min, v.y);
        y_max = std::max(y_max, v.y);
        h_max = std::max(h_max, v.h);
    }
}

cv::Matx33d rig_rotation(double roll_deg, double pitch_deg, double yaw_deg) {
    constexpr double kRad = 3.14159265358979323846 / 180.0;
    const double r = roll_deg * kRad, p = pitch_deg * kRad, w = yaw_deg * kRad;
    const cv::Matx33d roll(std::cos(r), 0, -std::sin(r), 0, 1, 0, std::sin(r), 0, std::cos(r));
    const cv::Matx33d pitch(1, 0, 0, 0, std::cos(p), -std::sin(p), 0, std::sin(p), std::cos(p));
    const cv::Matx33d yaw(std::cos(w), -std::sin(w), 0, std::sin(w), std::cos(w), 0, 0, 0, 1);
    return yaw * pitch * roll;
}

bool View::may_see(const Mesh& mesh) const {
    // Project the bounds at the highest and the lowest plausible height.
    const double z_near = height_mm - mesh.h_max;
    if (z_near <= 1.0)
        return true;
    const double half_w = (std::max(cx, width - cx) + 2) / fx, half_h = (std::max(cy, height - cy) + 2) / fy;
    const double z_far = height_mm + 400.0;
    // A tilted view reaches a little farther: 1.15x covers several degrees.
    const double tilt = rotation == cv::Matx33d::eye() ? 1.0 : 1.15;
    const double reach_x = tilt * half_w * std::max(z_near, z_far), reach_y = tilt * half_h * std::max(z_near, z_far);
    return mesh.x_max >= cam_x - reach_x && mesh.x_min <= cam_x + reach_x && mesh.y_max >= cam_y - reach_y &&
           mesh.y_min <= cam_y + reach_y;
}

void GBuffer::reset(int width, int height) {
    z.create(height, width);
    z.setTo(std::numeric_limits<float>::infinity());
    surface.create(height, width);
    surface.setTo(0);
    world.create(height, width);
    normal.create(height, width);
}

void rasterize(const Mesh& mesh, const View& view, GBuffer& gb) {
    if (mesh.indices.empty() || !view.may_see(mesh))
        return;
    struct P {
        float u, v, iz; // iz = 1/z
        bool ok;
    };
    thread_local std::vector<P> proj;
    proj.resize(mesh.vertices.size());
    const cv::Matx33d& R = view.rotation;
    for (size_t i = 0; i < mesh.vertices.size(); ++i) {
        const MeshVertex& mv = mesh.vertices[i];
        const double nx = mv.x - view.cam_x, ny = mv.y - view.cam_y, nz = view.height_mm - mv.h;
        const double x = R(0, 0) * nx + R(0, 1) * ny + R(0, 2) * nz;
        const double y = R(1, 0) * nx + R(1, 1) * ny + R(1, 2) * nz;
        const double z = R(2, 0) * nx + R(2, 1) * ny + R(2, 2) * nz;
        P& p = proj[i];
        p.ok = z > 1.0;
        if (!p.ok)
            continue;
        p.u = static_cast<float>(view.cx + view.fx * x / z);
        p.v = static_cast<float>(view.cy + view.fy * y / z);
        p.iz = static_cast<float>(1.0 / z);
    }
    const int W = view.width, H = view.height;
    for (size_t t = 0; t + 2 < mesh.indices.size(); t += 3) {
        const uint32_t i0 = mesh.indices[t], i1 = mesh.indices[t + 1], i2 = mesh.indices[t + 2];
        const P &a = proj[i0], &b = proj[i1], &c = proj[i2];
        if (!a.ok || !b.ok || !c.ok)
            continue;
        const float umin = std::min({a.u, b.u, c.u}), umax = std::max({a.u, b.u, c.u});
        const float vmin = std::min({a.v, b.v, c.v}), vmax = std::max({a.v, b.v, c.v});
        // Pixel centres are at integer coordinates.
        const int x0 = std::max(0, static_cast<int>(std::ceil(umin)));
        const int x1 = std::min(W - 1, static_cast<int>(std::floor(umax)));
        const int y0 = std::max(0, static_cast<int>(std::ceil(vmin)));
        const int y1 = std::min(H - 1, static_cast<int>(std::floor(vmax)));
        if (x0 > x1 || y0 > y1)
            continue;
        const float area = (b.u - a.u) * (c.v - a.v) - (b.v - a.v) * (c.u - a.u);
        if (std::abs(area) < 1e-9f)
            continue;
        const float inv_area = 1.0f / area;
        const MeshVertex &va = mesh.vertices[i0], &vb = mesh.vertices[i1], &vc = mesh.vertices[i2];
        for (int y = y0; y <= y1; ++y) {
            float* zrow = gb.z.ptr<float>(y);
            for (int x = x0; x <= x1; ++x) {
                const float px = static_cast<float>(x), py = static_cast<float>(y);
                const float w0 = ((b.u - px) * (c.v - py) - (b.v - py) * (c.u - px)) * inv_area;
                const float w1 = ((c.u - px) * (a.v - py) - (c.v - py) * (a.u - px)) * inv_area;
                const float w2 = 1.0f - w0 - w1;
                constexpr float eps = -1e-5f;
                if (w0 < eps || w1 < eps || w2 < eps)
                    continue;
                // Perspective-correct interpolation through 1/z.
                const float iz = w0 * a.iz + w1 * b.iz + w2 * c.iz;
                const float z = 1.0f / iz;
                if (z >= zrow[x])
                    continue;
                zrow[x] = z;
                const float b0 = w0 * a.iz * z, b1 = w1 * b.iz * z, b2 = 1.0f - b0 - b1;
                gb.surface(y, x) = mesh.surface;
                gb.world(y, x) = cv::Vec3f(b0 * va.x + b1 * vb.x + b2 * vc.x, b0 * va.y + b1 * vb.y + b2 * vc.y,
                                           b0 * va.h + b1 * vb.h + b2 * vc.h);
                gb.normal(y, x) = cv::Vec3f(b0 * va.nx + b1 * vb.nx + b2 * vc.nx, b0 * va.ny + b1 * vb.ny + b2 * vc.ny,
                                            b0 * va.nz + b1 * vb.nz + b2 * vc.nz);
            }
        }
    }
}

} // namespace capwatch::sim
