#include "capwatch/sim/rasterizer.h"

#include "capwatch/sim/noise.h"

#include <opencv2/imgproc.hpp>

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

namespace {

struct Projected {
    float u, v, iz; // iz = 1/z
    bool ok;
};

// Every vertex through the view's pinhole (per thread: frames render in parallel).
const std::vector<Projected>& project(const Mesh& mesh, const View& view) {
    thread_local std::vector<Projected> proj;
    proj.resize(mesh.vertices.size());
    const cv::Matx33d& R = view.rotation;
    for (size_t i = 0; i < mesh.vertices.size(); ++i) {
        const MeshVertex& mv = mesh.vertices[i];
        const double nx = mv.x - view.cam_x, ny = mv.y - view.cam_y, nz = view.height_mm - mv.h;
        const double x = R(0, 0) * nx + R(0, 1) * ny + R(0, 2) * nz;
        const double y = R(1, 0) * nx + R(1, 1) * ny + R(1, 2) * nz;
        const double z = R(2, 0) * nx + R(2, 1) * ny + R(2, 2) * nz;
        Projected& p = proj[i];
        p.ok = z > 1.0;
        if (!p.ok)
            continue;
        p.u = static_cast<float>(view.cx + view.fx * x / z);
        p.v = static_cast<float>(view.cy + view.fy * y / z);
        p.iz = static_cast<float>(1.0 / z);
    }
    return proj;
}

// One projected triangle: whether it covers an image point, at what depth,
// and the bed point and normal there (perspective-correct, through 1/z).
struct Triangle {
    const Projected *a, *b, *c;
    const MeshVertex *va, *vb, *vc;
    float inv_area;

    bool covers(float px, float py, float& w0, float& w1, float& w2) const {
        w0 = ((b->u - px) * (c->v - py) - (b->v - py) * (c->u - px)) * inv_area;
        w1 = ((c->u - px) * (a->v - py) - (c->v - py) * (a->u - px)) * inv_area;
        w2 = 1.0f - w0 - w1;
        constexpr float eps = -1e-5f;
        return w0 >= eps && w1 >= eps && w2 >= eps;
    }
    float depth(float w0, float w1, float w2) const { return 1.0f / (w0 * a->iz + w1 * b->iz + w2 * c->iz); }
    void surface_at(float w0, float w1, float z, cv::Vec3f& world, cv::Vec3f& normal) const {
        const float b0 = w0 * a->iz * z, b1 = w1 * b->iz * z, b2 = 1.0f - b0 - b1;
        world = cv::Vec3f(b0 * va->x + b1 * vb->x + b2 * vc->x, b0 * va->y + b1 * vb->y + b2 * vc->y,
                          b0 * va->h + b1 * vb->h + b2 * vc->h);
        normal = cv::Vec3f(b0 * va->nx + b1 * vb->nx + b2 * vc->nx, b0 * va->ny + b1 * vb->ny + b2 * vc->ny,
                           b0 * va->nz + b1 * vb->nz + b2 * vc->nz);
    }
};

// Calls visit(triangle, x0, x1, y0, y1) with the pixels whose centres lie
// within `margin_px` of the triangle's bounds.
template <class Visit>
void for_each_triangle(const Mesh& mesh, const View& view, float margin_px, Visit&& visit) {
    const std::vector<Projected>& proj = project(mesh, view);
    const int W = view.width, H = view.height;
    for (size_t t = 0; t + 2 < mesh.indices.size(); t += 3) {
        const uint32_t i0 = mesh.indices[t], i1 = mesh.indices[t + 1], i2 = mesh.indices[t + 2];
        const Projected &a = proj[i0], &b = proj[i1], &c = proj[i2];
        if (!a.ok || !b.ok || !c.ok)
            continue;
        const float umin = std::min({a.u, b.u, c.u}), umax = std::max({a.u, b.u, c.u});
        const float vmin = std::min({a.v, b.v, c.v}), vmax = std::max({a.v, b.v, c.v});
        // Pixel centres are at integer coordinates.
        const int x0 = std::max(0, static_cast<int>(std::ceil(umin - margin_px)));
        const int x1 = std::min(W - 1, static_cast<int>(std::floor(umax + margin_px)));
        const int y0 = std::max(0, static_cast<int>(std::ceil(vmin - margin_px)));
        const int y1 = std::min(H - 1, static_cast<int>(std::floor(vmax + margin_px)));
        if (x0 > x1 || y0 > y1)
            continue;
        const float area = (b.u - a.u) * (c.v - a.v) - (b.v - a.v) * (c.u - a.u);
        if (std::abs(area) < 1e-9f)
            continue;
        const Triangle tri{&a, &b, &c, &mesh.vertices[i0], &mesh.vertices[i1], &mesh.vertices[i2], 1.0f / area};
        visit(tri, x0, x1, y0, y1);
    }
}

} // namespace

void rasterize(const Mesh& mesh, const View& view, GBuffer& gb) {
    if (mesh.indices.empty() || !view.may_see(mesh))
        return;
    for_each_triangle(mesh, view, 0.0f, [&](const Triangle& tri, int x0, int x1, int y0, int y1) {
        for (int y = y0; y <= y1; ++y) {
            float* zrow = gb.z.ptr<float>(y);
            for (int x = x0; x <= x1; ++x) {
                float w0, w1, w2;
                if (!tri.covers(static_cast<float>(x), static_cast<float>(y), w0, w1, w2))
                    continue;
                const float z = tri.depth(w0, w1, w2);
                if (z >= zrow[x])
                    continue;
                zrow[x] = z;
                gb.surface(y, x) = mesh.surface;
                tri.surface_at(w0, w1, z, gb.world(y, x), gb.normal(y, x));
            }
        }
    });
}

void PixelSamples::choose(const GBuffer& gb) {
    const int W = gb.z.cols, H = gb.z.rows;
    slot.create(H, W);
    slot.setTo(-1);
    pixels.clear();
    // A jump of this much depth or normal between pixel centres means an
    // edge passes between them; inside a surface they change far less.
    constexpr float kDepthJumpMm = 5.0f, kNormalCos = 0.5f;
    const auto differs = [&](int y0, int x0, int y1, int x1) {
        if (gb.surface(y0, x0) != gb.surface(y1, x1))
            return true;
        if (gb.surface(y0, x0) == 0)
            return false;
        return std::abs(gb.z(y0, x0) - gb.z(y1, x1)) > kDepthJumpMm ||
               gb.normal(y0, x0).dot(gb.normal(y1, x1)) < kNormalCos;
    };
    cv::Mat1b edge(H, W, uint8_t{0});
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) {
            // Both pixels of a differing pair are chosen: the edge lies in one or the other.
            if (x + 1 < W && differs(y, x, y, x + 1))
                edge(y, x) = edge(y, x + 1) = 1;
            if (y + 1 < H && differs(y, x, y + 1, x))
                edge(y, x) = edge(y + 1, x) = 1;
        }
    cv::integral(edge, chosen_sum, CV_32S);
    for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x)
            if (edge(y, x)) {
                slot(y, x) = static_cast<int>(pixels.size());
                pixels.emplace_back(x, y);
            }
    const size_t n = pixels.size() * kPerPixel;
    offset.resize(n);
    for (size_t i = 0; i < pixels.size(); ++i) {
        Rng jitter(mix64(static_cast<uint64_t>(pixels[i].y) << 32 | static_cast<uint32_t>(pixels[i].x), 0x5A3F1E));
        int row_of[kPerPixel];
        for (int k = 0; k < kPerPixel; ++k)
            row_of[k] = k;
        for (int k = kPerPixel - 1; k > 0; --k) // Fisher-Yates: the rows in random order
            std::swap(row_of[k], row_of[jitter.next() % static_cast<uint64_t>(k + 1)]);
        for (int k = 0; k < kPerPixel; ++k) {
            const double du = (k + jitter.uniform()) / kPerPixel, dv = (row_of[k] + jitter.uniform()) / kPerPixel;
            offset[i * kPerPixel + k] = cv::Point2f(static_cast<float>(du - 0.5), static_cast<float>(dv - 0.5));
        }
    }
    z.assign(n, std::numeric_limits<float>::infinity());
    surface.assign(n, 0);
    world.assign(n, cv::Vec3f());
    normal.assign(n, cv::Vec3f());
}

void rasterize_samples(const Mesh& mesh, const View& view, PixelSamples& samples) {
    if (mesh.indices.empty() || samples.pixels.empty() || !view.may_see(mesh))
        return;
    constexpr int K = PixelSamples::kPerPixel;
    // A pixel's samples lie up to half a pixel from its centre.
    const cv::Mat1i& sum = samples.chosen_sum;
    for_each_triangle(mesh, view, 0.5f, [&](const Triangle& tri, int x0, int x1, int y0, int y1) {
        if (sum(y1 + 1, x1 + 1) - sum(y0, x1 + 1) - sum(y1 + 1, x0) + sum(y0, x0) == 0)
            return;
        for (int y = y0; y <= y1; ++y) {
            const int* slot_row = samples.slot.ptr<int>(y);
            for (int x = x0; x <= x1; ++x) {
                if (slot_row[x] < 0)
                    continue;
                const size_t first = static_cast<size_t>(slot_row[x]) * K;
                for (size_t s = first; s < first + K; ++s) {
                    float w0, w1, w2;
                    if (!tri.covers(static_cast<float>(x) + samples.offset[s].x, static_cast<float>(y) + samples.offset[s].y,
                                    w0, w1, w2))
                        continue;
                    const float z = tri.depth(w0, w1, w2);
                    if (z >= samples.z[s])
                        continue;
                    samples.z[s] = z;
                    samples.surface[s] = mesh.surface;
                    tri.surface_at(w0, w1, z, samples.world[s], samples.normal[s]);
                }
            }
        }
    });
}

} // namespace capwatch::sim
