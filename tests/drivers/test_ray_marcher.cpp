// The ray-marched renderer against the rasterizer: two renderers that share
// no code must see the same bed from the same rig, pixel for pixel, where
// their models agree (casing and cap tops; the rasterizer's caps have a
// rolled skirt under the rim, the height field a wall). A convention that
// differs between them (pixel centres, the rig's rotation, the depth's
// axis) shows here first.
#include "capwatch/sim/ray_marcher.h"
#include "capwatch/sim/renderer.h"

#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <map>
#include <vector>

using namespace capwatch::sim;

namespace {

double median(std::vector<double> v) {
    if (v.empty())
        return 1e9;
    std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
    return v[v.size() / 2];
}

struct Agreement {
    double casing_z_mm = 1e9, cap_z_mm = 1e9; // median |z difference| where both see that surface
    double cap_pixel_iou = 0;                 // the pixels on which each sees a cap top
    double cap_centroid_px = 1e9;             // mean image offset of each cap's top pixels' centroid
    size_t casing_pixels = 0, caps = 0;
};

// `marched` may differ from `rastered` in its rig only (the same bed).
Agreement compare(const BedScenario& rastered, const BedScenario& marched, cv::Point2d camera_at) {
    const BedModel model(rastered), model_b(marched);
    const BedState state = model.state_at(34.0);
    // A quarter-size camera: the same view at a sixteenth of the rays.
    SimCamera camera;
    camera.width = 320;
    camera.height = 180;
    camera.fx = camera.fy = 693.0 / 4;
    camera.cx = 159.5;
    camera.cy = 89.5;
    const BedRenderer raster(model, camera);
    const RenderedFrame a = raster.render(raster.prepare(state, 1), camera_at, 11);
    const RenderedFrame b = RayMarcher(model_b, state).render(camera, camera_at, 11);
    Agreement out;
    std::vector<double> casing, cap;
    size_t both = 0, either = 0;
    std::map<int, cv::Point3d> sum_a, sum_b; // x, y, count per cap id
    for (int v = 0; v < camera.height; ++v)
        for (int u = 0; u < camera.width; ++u) {
            const SurfaceKind ka = surface_kind(a.surface(v, u)), kb = surface_kind(b.surface(v, u));
            // Cap tops: the surface both models share (below the rim the
            // rasterizer has a rolled skirt, the height field a wall).
            const bool cap_a = ka == SurfaceKind::CapTop, cap_b = kb == SurfaceKind::CapTop;
            const double dz = std::abs(a.true_z(v, u) - b.true_z(v, u));
            if (ka == SurfaceKind::Casing && kb == SurfaceKind::Casing)
                casing.push_back(dz);
            if (ka == SurfaceKind::CapTop && kb == SurfaceKind::CapTop &&
                surface_id(a.surface(v, u)) == surface_id(b.surface(v, u)))
                cap.push_back(dz);
            both += cap_a && cap_b;
            either += cap_a || cap_b;
            if (cap_a)
                sum_a[surface_id(a.surface(v, u))] += cv::Point3d(u, v, 1);
            if (cap_b)
                sum_b[surface_id(b.surface(v, u))] += cv::Point3d(u, v, 1);
        }
    out.casing_pixels = casing.size();
    out.casing_z_mm = median(casing);
    out.cap_z_mm = median(cap);
    out.cap_pixel_iou = either ? static_cast<double>(both) / static_cast<double>(either) : 0.0;
    std::vector<double> offsets;
    for (const auto& [id, sa] : sum_a) {
        const auto it = sum_b.find(id);
        if (it == sum_b.end() || sa.z < 30 || it->second.z < 30)
            continue;
        offsets.push_back(
            std::hypot(sa.x / sa.z - it->second.x / it->second.z, sa.y / sa.z - it->second.y / it->second.z));
    }
    out.caps = offsets.size();
    double sum = 0;
    for (const double o : offsets)
        sum += o;
    out.cap_centroid_px = offsets.empty() ? 1e9 : sum / static_cast<double>(offsets.size());
    UNSCOPED_INFO("casing |dz| median " << out.casing_z_mm << " mm over " << out.casing_pixels << " px, cap top |dz| "
                  << out.cap_z_mm << " mm, cap pixels IoU " << out.cap_pixel_iou << ", cap centroids "
                  << out.cap_centroid_px << " px apart over " << out.caps << " caps");
    return out;
}

void check(const Agreement& g) {
    REQUIRE(g.casing_pixels > 5000);
    REQUIRE(g.caps > 20);
    CHECK(g.casing_z_mm < 0.1);
    CHECK(g.cap_z_mm < 0.3);
    CHECK(g.cap_pixel_iou > 0.97);
    CHECK(g.cap_centroid_px < 0.1);
}

} // namespace

TEST_CASE("The ray marcher and the rasterizer see the same bed from a level rig", "[sim][render]") {
    BedScenario s = scenario_preset("default");
    s.seed = 311;
    check(compare(s, s, {0.4, 420.0}));
}

TEST_CASE("The ray marcher and the rasterizer see the same bed from a tilted, yawed, high rig", "[sim][render]") {
    BedScenario s = scenario_preset("default");
    s.seed = 311;
    s.rig.roll_deg = 1.0;
    s.rig.pitch_deg = -0.8;
    s.rig.yaw_deg = 0.5;
    s.rig.height_error_mm = 12.0;
    check(compare(s, s, {-2.0, 600.0}));
    // The comparison can tell: the yaw turned the other way (a sign
    // convention apart) moves the caps a pixel and more.
    BedScenario flipped = s;
    flipped.rig.yaw_deg = -0.5;
    CHECK(compare(s, flipped, {-2.0, 600.0}).cap_centroid_px > 0.5);
}
