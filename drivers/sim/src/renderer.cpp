#include "capwatch/sim/renderer.h"

#include "capwatch/sim/noise.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace capwatch::sim {
namespace {

constexpr double kTwoPi = 6.283185307179586;
constexpr double kCasingStepMm = 2.0; // casing mesh spacing: ~1.9 px, finer than its relief

MeshVertex vertex(double x, double y, double h, cv::Vec3f n) {
    return {static_cast<float>(x), static_cast<float>(y), static_cast<float>(h), n[0], n[1], n[2]};
}

void add_quad(Mesh& m, cv::Point3d a, cv::Point3d b, cv::Point3d c, cv::Point3d d, cv::Vec3f n) {
    const auto base = static_cast<uint32_t>(m.vertices.size());
    for (const auto& p : {a, b, c, d})
        m.vertices.push_back(vertex(p.x, p.y, p.z, n));
    for (uint32_t i : {0u, 1u, 2u, 0u, 2u, 3u})
        m.indices.push_back(base + i);
}

// A regular grid of (nx+1) x (ny+1) vertices made into triangles.
void grid_indices(Mesh& m, uint32_t base, int nx, int ny) {
    for (int r = 0; r < ny; ++r)
        for (int c = 0; c < nx; ++c) {
            const uint32_t i = base + static_cast<uint32_t>(r * (nx + 1) + c);
            const uint32_t j = i + static_cast<uint32_t>(nx + 1);
            for (uint32_t k : {i, i + 1, j + 1, i, j + 1, j})
                m.indices.push_back(k);
        }
}

} // namespace

Mesh cap_mesh(const CapState& cap) {
    Mesh m;
    m.surface = surface_code(SurfaceKind::CapTop, cap.id);
    const double r = cap.radius_mm();
    const double a = r * (1.0 + cap.elongation), b = r / (1.0 + cap.elongation);
    const double co = std::cos(cap.orientation_rad), si = std::sin(cap.orientation_rad);
    // Rings crowd toward the rim, where the dome turns steep.
    const int rings = 12;
    const int sectors = std::clamp(static_cast<int>(std::ceil(kTwoPi * r / 2.5)), 24, 96);
    auto place = [&](double q, double theta, double& x, double& y) {
        const double xp = a * q * std::cos(theta), yp = b * q * std::sin(theta);
        x = cap.x_mm + xp * co - yp * si;
        y = cap.y_mm + xp * si + yp * co;
    };
    m.vertices.push_back(vertex(cap.x_mm, cap.y_mm, cap.top_mm, {0, 0, 1}));
    for (int i = 1; i <= rings; ++i) {
        const double q = std::sin(0.5 * 3.14159265358979 * i / rings);
        for (int s = 0; s < sectors; ++s) {
            double x, y;
            place(std::min(q, 0.9995), kTwoPi * s / sectors, x, y);
            const double h = std::max(cap.edge_mm, cap.height_at(x, y));
            m.vertices.push_back(vertex(x, y, h, cap.normal_at(x, y)));
        }
    }
    const auto ring = [&](int i, int s) { return static_cast<uint32_t>(1 + (i - 1) * sectors + (s % sectors)); };
    for (int s = 0; s < sectors; ++s) {
        m.indices.insert(m.indices.end(), {0u, ring(1, s), ring(1, s + 1)});
        for (int i = 1; i < rings; ++i)
            m.indices.insert(m.indices.end(),
                             {ring(i, s), ring(i + 1, s), ring(i + 1, s + 1), ring(i, s), ring(i + 1, s + 1), ring(i, s + 1)});
    }
    m.update_bounds();
    return m;
}

namespace {
// The skirt under a cap's rim: rim -> rolled edge -> stem foot on the casing.
Mesh skirt_mesh(const CapState& cap, const BedModel& model) {
    Mesh m;
    m.surface = surface_code(SurfaceKind::CapSide, cap.id);
    const double r = cap.radius_mm();
    const double a = r * (1.0 + cap.elongation), b = r / (1.0 + cap.elongation);
    const double co = std::cos(cap.orientation_rad), si = std::sin(cap.orientation_rad);
    const int sectors = std::clamp(static_cast<int>(std::ceil(kTwoPi * r / 2.5)), 24, 96);
    const double qs[3] = {0.9995, 0.93, 0.55};
    for (int k = 0; k < 3; ++k) {
        for (int s = 0; s < sectors; ++s) {
            const double th = kTwoPi * s / sectors;
            const double xp = a * qs[k] * std::cos(th), yp = b * qs[k] * std::sin(th);
            const double x = cap.x_mm + xp * co - yp * si, y = cap.y_mm + xp * si + yp * co;
            const double ground = model.casing_height(x, y) - 1.0;
            const double h = k == 0 ? cap.edge_mm : k == 1 ? ground + 0.45 * (cap.edge_mm - ground) : ground;
            cv::Vec3f n(static_cast<float>(std::cos(th) * co - std::sin(th) * si),
                        static_cast<float>(std::cos(th) * si + std::sin(th) * co), k == 0 ? 0.1f : -0.3f);
            m.vertices.push_back(vertex(x, y, h, n / cv::norm(n)));
        }
    }
    for (int k = 0; k < 2; ++k)
        for (int s = 0; s < sectors; ++s) {
            const auto i = static_cast<uint32_t>(k * sectors + s);
            const auto i1 = static_cast<uint32_t>(k * sectors + (s + 1) % sectors);
            const auto j = i + static_cast<uint32_t>(sectors), j1 = i1 + static_cast<uint32_t>(sectors);
            m.indices.insert(m.indices.end(), {i, j, j1, i, j1, i1});
        }
    m.update_bounds();
    return m;
}
} // namespace

BedRenderer::BedRenderer(const BedModel& model, const SimCamera& camera) : m_model(model), m_camera(camera) {
    // Render the rig as it is, not as the capture set will report it.
    const BedScenario::Rig& rig = model.scenario().rig;
    m_camera.height_mm += rig.height_error_mm;
    m_rotation = rig_rotation(rig.roll_deg, rig.pitch_deg, rig.yaw_deg);
    build_static_meshes();
}

void BedRenderer::build_static_meshes() {
    const auto& s = m_model.scenario();
    for (const Bin& bin : m_model.bins()) {
        // Casing: split in tiles so view culling drops what a frame cannot see.
        const double tile = 100.0;
        for (double ty = bin.inner_y0; ty < bin.inner_y1 - 1e-6; ty += tile) {
            for (double tx = bin.inner_x0; tx < bin.inner_x1 - 1e-6; tx += tile) {
                const double tx1 = std::min(tx + tile, bin.inner_x1), ty1 = std::min(ty + tile, bin.inner_y1);
                const int nx = std::max(1, static_cast<int>(std::ceil((tx1 - tx) / kCasingStepMm)));
                const int ny = std::max(1, static_cast<int>(std::ceil((ty1 - ty) / kCasingStepMm)));
                Mesh m;
                m.surface = surface_code(SurfaceKind::Casing);
                for (int r = 0; r <= ny; ++r)
                    for (int c = 0; c <= nx; ++c) {
                        const double x = tx + (tx1 - tx) * c / nx, y = ty + (ty1 - ty) * r / ny;
                        const double e = 0.7;
                        const double gx = (m_model.casing_height(x + e, y) - m_model.casing_height(x - e, y)) / (2 * e);
                        const double gy = (m_model.casing_height(x, y + e) - m_model.casing_height(x, y - e)) / (2 * e);
                        cv::Vec3f n(static_cast<float>(-gx), static_cast<float>(-gy), 1.0f);
                        m.vertices.push_back(vertex(x, y, m_model.casing_height(x, y), n / cv::norm(n)));
                    }
                grid_indices(m, 0, nx, ny);
                m.update_bounds();
                m_static.push_back(std::move(m));
            }
        }
        // Rims: four walls, each a top, an inner face down below the casing
        // (no crack at the casing's edge) and an outer face down to the floor.
        const double top = s.rim_height_mm, floor = -s.floor_below_casing_mm;
        struct Wall {
            double x0, y0, x1, y1; // footprint
            cv::Vec3f inward;
        };
        const Wall walls[4] = {
            {bin.x0, bin.y0, bin.x1, bin.inner_y0, {0, 1, 0}},
            {bin.x0, bin.inner_y1, bin.x1, bin.y1, {0, -1, 0}},
            {bin.x0, bin.inner_y0, bin.inner_x0, bin.inner_y1, {1, 0, 0}},
            {bin.inner_x1, bin.inner_y0, bin.x1, bin.inner_y1, {-1, 0, 0}},
        };
        for (const Wall& w : walls) {
            Mesh m;
            m.surface = surface_code(SurfaceKind::Rim);
            add_quad(m, {w.x0, w.y0, top}, {w.x1, w.y0, top}, {w.x1, w.y1, top}, {w.x0, w.y1, top}, {0, 0, 1});
            const bool along_x = w.inward[1] != 0;
            // The face toward the casing and the face away from it.
            for (int side = 0; side < 2; ++side) {
                const bool inner = side == 0;
                const cv::Vec3f n = inner ? w.inward : -w.inward;
                const double bottom = inner ? -5.0 : floor;
                if (along_x) {
                    const bool low_y = (w.inward[1] > 0) != inner; // face at y0 or y1
                    const double y = low_y ? w.y0 : w.y1;
                    add_quad(m, {w.x0, y, top}, {w.x1, y, top}, {w.x1, y, bottom}, {w.x0, y, bottom}, n);
                } else {
                    const bool low_x = (w.inward[0] > 0) != inner;
                    const double x = low_x ? w.x0 : w.x1;
                    add_quad(m, {x, w.y0, top}, {x, w.y1, top}, {x, w.y1, bottom}, {x, w.y0, bottom}, n);
                }
            }
            m.update_bounds();
            m_static.push_back(std::move(m));
        }
    }
    // The shelf beside and between the bins.
    Mesh floor;
    floor.surface = surface_code(SurfaceKind::Floor);
    const double fx0 = -1200, fx1 = 1200, fy0 = -1200, fy1 = 2400, step = 100;
    const int nx = static_cast<int>((fx1 - fx0) / step), ny = static_cast<int>((fy1 - fy0) / step);
    for (int r = 0; r <= ny; ++r)
        for (int c = 0; c <= nx; ++c)
            floor.vertices.push_back(vertex(fx0 + c * step, fy0 + r * step, -s.floor_below_casing_mm, {0, 0, 1}));
    grid_indices(floor, 0, nx, ny);
    floor.update_bounds();
    m_static.push_back(std::move(floor));
}

SimScene BedRenderer::prepare(const BedState& state, int scan_index) const {
    SimScene scene;
    scene.scan_index = scan_index;
    for (const CapState& cap : state.caps) {
        const auto id = static_cast<size_t>(cap.id);
        if (scene.cap_albedo.size() <= id)
            scene.cap_albedo.resize(id + 1);
        scene.cap_albedo[id] = cap.albedo;
        scene.caps.push_back(cap_mesh(cap));
        scene.caps.push_back(skirt_mesh(cap, m_model));
    }
    // The panel's output drifts between scans (temperature, ageing, mains).
    Rng rng(mix64(m_model.scenario().seed, mix64(0x11647, static_cast<uint64_t>(scan_index))));
    const double drift = m_model.scenario().illumination_drift;
    scene.light_gain = static_cast<float>(1.0 + drift * (0.7 * std::sin(scan_index * 0.37) + 0.3 * rng.normal()));
    scene.light_tint = cv::Vec3f(static_cast<float>(1.0 + 0.3 * drift * rng.normal()), 1.0f,
                                 static_cast<float>(1.0 + 0.3 * drift * rng.normal()));
    return scene;
}

cv::Vec3f BedRenderer::shade(const SimScene& scene, int32_t surface, const cv::Vec3f& p, const cv::Vec3f& n_in,
                             const cv::Point3d& eye) const {
    const SurfaceKind kind = surface_kind(surface);
    cv::Vec3f n = n_in;
    const float nn = static_cast<float>(cv::norm(n));
    n = nn > 1e-6f ? n / nn : cv::Vec3f(0, 0, 1);
    cv::Vec3f albedo;
    float spec_strength = 0.0f, ambient = 0.32f;
    const uint64_t seed = m_model.scenario().seed;
    switch (kind) {
    case SurfaceKind::Casing:
        albedo = m_model.casing_albedo(p[0], p[1]);
        break;
    case SurfaceKind::Rim: {
        const float k = 1.0f + 0.04f * value_noise(p[0] / 30.0, p[1] / 30.0 + p[2] / 30.0, seed);
        albedo = cv::Vec3f(0.74f, 0.76f, 0.76f) * k;
        spec_strength = 0.12f;
        break;
    }
    case SurfaceKind::Floor: {
        const float k = 1.0f + 0.25f * fbm(p[0] / 20.0, p[1] / 20.0, 3, mix64(seed, 5));
        albedo = cv::Vec3f(0.33f, 0.34f, 0.35f) * k;
        break;
    }
    case SurfaceKind::CapTop:
    case SurfaceKind::CapSide: {
        const auto id = static_cast<size_t>(surface_id(surface));
        albedo = id < scene.cap_albedo.size() ? scene.cap_albedo[id] : cv::Vec3f(0.8f, 0.86f, 0.9f);
        albedo *= 1.0f + 0.035f * fbm(p[0] / 4.0, p[1] / 4.0, 2, mix64(seed, 9)); // mottling
        if (kind == SurfaceKind::CapTop) {
            spec_strength = 0.22f;
        } else {
            albedo *= 0.82f; // the rolled edge and veil are a little darker
            ambient = 0.4f;
        }
        break;
    }
    default:
        return {0, 0, 0};
    }
    const cv::Vec3f light_dir = cv::Vec3f(0.08f, -0.12f, 1.0f) / static_cast<float>(cv::norm(cv::Vec3f(0.08f, -0.12f, 1.0f)));
    const float diffuse = std::max(0.0f, n.dot(light_dir));
    cv::Vec3f out = albedo * (ambient + 0.68f * diffuse);
    if (spec_strength > 0) {
        cv::Vec3f view(static_cast<float>(eye.x - p[0]), static_cast<float>(eye.y - p[1]), static_cast<float>(eye.z - p[2]));
        view /= static_cast<float>(cv::norm(view));
        cv::Vec3f half = view + light_dir;
        half /= static_cast<float>(cv::norm(half));
        const float s = std::pow(std::max(0.0f, n.dot(half)), 40.0f) * spec_strength;
        out += cv::Vec3f(s, s, s);
    }
    return out;
}

RenderedFrame BedRenderer::render(const SimScene& scene, cv::Point2d cam, uint64_t frame_seed) const {
    const SimCamera& c = m_camera;
    View view;
    view.width = c.width;
    view.height = c.height;
    view.fx = c.fx;
    view.fy = c.fy;
    view.cx = c.cx;
    view.cy = c.cy;
    view.height_mm = c.height_mm;
    view.cam_x = cam.x;
    view.cam_y = cam.y;
    view.rotation = m_rotation;
    GBuffer gb;
    gb.reset(c.width, c.height);
    for (const Mesh& m : m_static)
        rasterize(m, view, gb);
    for (const Mesh& m : scene.caps)
        rasterize(m, view, gb);

    RenderedFrame f;
    f.true_z = gb.z;
    f.surface = gb.surface;
    const cv::Point3d eye(cam.x, cam.y, c.height_mm);
    const double r2max = c.cx * c.cx + c.cy * c.cy;
    const auto colour = [&](int32_t code, const cv::Vec3f& world, const cv::Vec3f& normal) {
        return code == 0 ? cv::Vec3f(0, 0, 0) : shade(scene, code, world, normal, eye);
    };
    // Where an edge passes, the pixel's colour is the mean over its area, as
    // a sensor's pixel integrates it: a point sample would place every edge
    // at a pixel's border wherever it truly lies (the bins' width measures
    // a length on those edges, to a fraction of a pixel).
    PixelSamples samples;
    samples.choose(gb);
    cv::Mat3f lin(c.height, c.width);
    for (int v = 0; v < c.height; ++v)
        for (int u = 0; u < c.width; ++u)
            if (samples.slot(v, u) < 0)
                lin(v, u) = colour(gb.surface(v, u), gb.world(v, u), gb.normal(v, u));
    for (const Mesh& m : m_static)
        rasterize_samples(m, view, samples);
    for (const Mesh& m : scene.caps)
        rasterize_samples(m, view, samples);
    constexpr int kPerPixel = PixelSamples::kPerPixel;
    for (size_t i = 0; i < samples.pixels.size(); ++i) {
        cv::Vec3f sum(0, 0, 0);
        for (size_t s = i * kPerPixel; s < (i + 1) * kPerPixel; ++s)
            sum += colour(samples.surface[s], samples.world[s], samples.normal[s]);
        lin(samples.pixels[i]) = sum / static_cast<float>(kPerPixel);
    }
    for (int v = 0; v < c.height; ++v) {
        for (int u = 0; u < c.width; ++u) {
            // The panel lights the middle of the view best (and the lens vignettes).
            const double r2 = ((u - c.cx) * (u - c.cx) + (v - c.cy) * (v - c.cy)) / r2max;
            const float light = scene.light_gain * static_cast<float>(1.0 - 0.22 * r2);
            const cv::Vec3f col = lin(v, u);
            lin(v, u) = cv::Vec3f(col[0] * scene.light_tint[0], col[1] * scene.light_tint[1], col[2] * scene.light_tint[2]) * light;
        }
    }
    cv::GaussianBlur(lin, lin, cv::Size(0, 0), 0.7); // optics and demosaicing
    cv::RNG rng(mix64(frame_seed, 0xC0101));
    cv::Mat3f sensor(c.height, c.width);
    rng.fill(sensor, cv::RNG::NORMAL, 0.0, m_model.scenario().image_noise_dn / 255.0);
    lin += sensor;
    Rng fault(mix64(frame_seed, 0xDA4C));
    if (fault.uniform() < m_model.scenario().dark_frame_share)
        lin *= 0.015; // the panel did not come on
    lin.convertTo(f.rgb, CV_8UC3, 255.0);
    add_depth_artefacts(f, frame_seed);
    return f;
}

void BedRenderer::add_depth_artefacts(RenderedFrame& f, uint64_t seed) const {
    const SimCamera& c = m_camera;
    const int W = c.width, H = c.height;
    const double fb = c.fx * c.baseline_mm;
    const auto& sc = m_model.scenario();

    // Block matching assigns the nearer depth to a few pixels beyond an edge.
    // Its width varies with the matcher's window and the texture: 1-3 px.
    cv::Mat1f z = f.true_z.clone();
    cv::Mat1f zmin;
    Rng fat(mix64(seed, 0xFA7));
    const int widest = std::max(0, sc.depth_fattening_px);
    const int half = widest > 0 ? 1 + static_cast<int>(fat.next() % static_cast<uint64_t>(widest)) : 0;
    if (half > 0) {
        cv::erode(z, zmin, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(2 * half + 1, 3)));
        for (int v = 0; v < H; ++v)
            for (int u = 0; u < W; ++u)
                if (z(v, u) - zmin(v, u) > 12.0f)
                    z(v, u) = zmin(v, u);
    }

    // Correlated matching error: white noise blurred over the block size,
    // rescaled to unit variance, times the stereo depth error at Z.
    cv::RNG rng(mix64(seed, 0xDE97));
    cv::Mat1f field(H, W), white(H, W);
    rng.fill(field, cv::RNG::NORMAL, 0.0, 1.0);
    rng.fill(white, cv::RNG::NORMAL, 0.0, 1.0);
    const double blur_px = 2.0;
    cv::GaussianBlur(field, field, cv::Size(0, 0), blur_px);
    field *= static_cast<float>(std::sqrt(4.0 * 3.14159265358979) * blur_px);

    cv::Mat1b invalid(H, W, uint8_t{0});
    // Points the right camera cannot see (occluded by something nearer to
    // their right) or that fall outside its image have no depth.
    for (int v = 0; v < H; ++v) {
        double min_xr = 1e30;
        for (int u = W - 1; u >= 0; --u) {
            const float zz = z(v, u);
            if (!std::isfinite(zz)) {
                invalid(v, u) = 1;
                continue;
            }
            const double xr = u - fb / zz;
            if (xr < 0.0 || min_xr < xr + 0.3)
                invalid(v, u) = 1;
            min_xr = std::min(min_xr, xr);
        }
    }
    // Textureless or specular spots: more often on smooth white caps.
    Rng holes(mix64(seed, 0x401E5));
    const int blobs = holes.poisson(sc.depth_hole_blobs);
    for (int b = 0, tries = 0; b < blobs && tries < 50 * blobs + 50; ++tries) {
        const int u = static_cast<int>(holes.uniform(0, W)), v = static_cast<int>(holes.uniform(0, H));
        const bool on_cap = surface_kind(f.surface(v, u)) == SurfaceKind::CapTop;
        if (holes.uniform() > (on_cap ? 0.85 : 0.2))
            continue;
        cv::circle(invalid, {u, v}, static_cast<int>(holes.uniform(2, 9)), cv::Scalar(1), cv::FILLED);
        ++b;
    }
    f.depth = cv::Mat(H, W, CV_16UC1, cv::Scalar(0));
    const double sigma_scale = sc.depth_noise_scale * c.disparity_sigma_px / fb;
    const double depth_gain = 1.0 + sc.rig.depth_scale_error, depth_offset = sc.rig.depth_offset_mm;
    for (int v = 0; v < H; ++v) {
        const cv::Vec3b* rgb = f.rgb.ptr<cv::Vec3b>(v);
        auto* out = f.depth.ptr<uint16_t>(v);
        for (int u = 0; u < W; ++u) {
            if (invalid(v, u))
                continue;
            if (rgb[u][0] >= 252 && rgb[u][1] >= 252 && rgb[u][2] >= 252)
                continue; // saturated highlight: nothing to match
            const double zz = z(v, u);
            const double sigma = sigma_scale * zz * zz;
            const double noisy = depth_gain * (zz + sigma * (0.95 * field(v, u) + 0.3 * white(v, u))) + depth_offset;
            out[u] = cv::saturate_cast<uint16_t>(std::lround(noisy / c.depth_unit_mm));
        }
    }
}

} // namespace capwatch::sim
