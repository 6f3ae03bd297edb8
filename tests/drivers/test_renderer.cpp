// The simulated camera: pinhole projection, stereo-like depth, determinism.
#include "capwatch/sim/renderer.h"

#include <catch2/catch.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>

using namespace capwatch::sim;

namespace {
struct Rig {
    BedModel model;
    BedRenderer renderer;
    BedState state;
    SimScene scene;
    explicit Rig(uint64_t seed, double t = 36.0)
        : model([&] {
              BedScenario s = scenario_preset("default");
              s.seed = seed;
              return s;
          }()),
          renderer(model, SimCamera{}), state(model.state_at(t)), scene(renderer.prepare(state, 1)) {}
};

// A cap whose outline, grown by `margin`, overlaps no other cap and lies
// well inside the image from `cam`.
const CapState* isolated_cap(const BedState& st, cv::Point2d cam, double margin) {
    for (const CapState& c : st.caps) {
        if (std::abs(c.x_mm - cam.x) > 200 || std::abs(c.y_mm - cam.y) > 150 || c.diameter_mm < 25)
            continue;
        bool alone = true;
        for (const CapState& o : st.caps)
            if (o.id != c.id && std::hypot(o.x_mm - c.x_mm, o.y_mm - c.y_mm) < c.radius_mm() + o.radius_mm() + margin)
                alone = false;
        if (alone)
            return &c;
    }
    return nullptr;
}
} // namespace

TEST_CASE("A cap's top appears where the pinhole model puts it", "[sim][render]") {
    Rig rig(101);
    const cv::Point2d cam(0.3, 420.0);
    const RenderedFrame f = rig.renderer.render(rig.scene, cam, 7);
    const SimCamera& c = rig.renderer.camera();
    const CapState* cap = isolated_cap(rig.state, cam, 10.0);
    REQUIRE(cap != nullptr);
    const double z = c.height_mm - cap->top_mm;
    const double u = c.cx + c.fx * (cap->x_mm - cam.x) / z, v = c.cy + c.fy * (cap->y_mm - cam.y) / z;
    // The nearest pixel of the cap in the noise-free depth is its top.
    double best = 1e9;
    cv::Point at;
    for (int dv = -20; dv <= 20; ++dv)
        for (int du = -20; du <= 20; ++du) {
            const int pu = static_cast<int>(std::lround(u)) + du, pv = static_cast<int>(std::lround(v)) + dv;
            if (f.true_z(pv, pu) < best) {
                best = f.true_z(pv, pu);
                at = {pu, pv};
            }
        }
    CHECK(std::hypot(at.x - u, at.y - v) < 2.0);
    CHECK(best == Approx(z).margin(0.5));
    CHECK(surface_kind(f.surface(at)) == SurfaceKind::CapTop);
    CHECK(surface_id(f.surface(at)) == cap->id);
}

TEST_CASE("Depth noise is stereo-like: about 1-2 mm at 0.75 m and correlated", "[sim][render]") {
    Rig rig(102);
    const RenderedFrame f = rig.renderer.render(rig.scene, {0.0, 420.0}, 9);
    std::vector<double> err;
    double corr_num = 0, corr_den = 0;
    for (int v = 100; v < 620; v += 3)
        for (int u = 420; u < 860; u += 3) {
            if (surface_kind(f.surface(v, u)) != SurfaceKind::Casing || !f.depth.at<uint16_t>(v, u) ||
                !f.depth.at<uint16_t>(v, u + 1) || surface_kind(f.surface(v, u + 1)) != SurfaceKind::Casing)
                continue;
            const double e0 = f.depth.at<uint16_t>(v, u) * 0.1 - f.true_z(v, u);
            const double e1 = f.depth.at<uint16_t>(v, u + 1) * 0.1 - f.true_z(v, u + 1);
            if (std::abs(e0) > 8 || std::abs(e1) > 8)
                continue; // fattening at a cap edge, not noise
            err.push_back(std::abs(e0));
            corr_num += e0 * e1;
            corr_den += e0 * e0;
        }
    REQUIRE(err.size() > 5000);
    std::sort(err.begin(), err.end());
    const double median_abs = err[err.size() / 2];
    // Median |error| of a normal is 0.674 sigma; sigma ~1.3 mm at 749 mm.
    CHECK(median_abs > 0.5);
    CHECK(median_abs < 1.5);
    CHECK(corr_num / corr_den > 0.6); // neighbours share most of their error
}

TEST_CASE("Depth has holes where stereo fails: left of tall caps and at the left border", "[sim][render]") {
    Rig rig(103);
    const cv::Point2d cam(0.0, 420.0);
    const RenderedFrame f = rig.renderer.render(rig.scene, cam, 11);
    const SimCamera& c = rig.renderer.camera();
    // No match for the left columns: the right camera does not see them.
    for (int v = 0; v < c.height; v += 37)
        CHECK(f.depth.at<uint16_t>(v, 10) == 0);
    // Occlusion strips sit on the left of caps (the right camera's blind side).
    long left_holes = 0, right_holes = 0;
    for (const CapState& cap : rig.state.caps) {
        const double z = c.height_mm;
        const int u = static_cast<int>(c.cx + c.fx * (cap.x_mm - cam.x) / z);
        const int v = static_cast<int>(c.cy + c.fy * (cap.y_mm - cam.y) / z);
        const int r = static_cast<int>(cap.radius_mm() * c.fx / z);
        if (u - r - 8 < 80 || u + r + 8 >= c.width || v < 0 || v >= c.height)
            continue;
        for (int k = 1; k <= 6; ++k) {
            left_holes += f.depth.at<uint16_t>(v, u - r - k) == 0;
            right_holes += f.depth.at<uint16_t>(v, u + r + k) == 0;
        }
    }
    CHECK(left_holes > 3 * right_holes + 20);
    const double hole_share = double(cv::countNonZero(f.depth == 0)) / (c.width * c.height);
    CHECK(hole_share > 0.02);
    CHECK(hole_share < 0.2);
}

TEST_CASE("Frames are identical for a seed", "[sim][render]") {
    Rig a(104), b(104);
    const RenderedFrame fa = a.renderer.render(a.scene, {0.0, 200.0}, 5);
    const RenderedFrame fb = b.renderer.render(b.scene, {0.0, 200.0}, 5);
    CHECK(cv::countNonZero(fa.depth != fb.depth) == 0);
    cv::Mat diff;
    cv::absdiff(fa.rgb, fb.rgb, diff);
    CHECK(cv::countNonZero(diff.reshape(1)) == 0);
    const RenderedFrame fc = a.renderer.render(a.scene, {0.0, 200.0}, 6); // another grab: new noise
    CHECK(cv::countNonZero(fa.depth != fc.depth) > 1000);
}

TEST_CASE("The light drifts between scans and caps are bright on dark casing", "[sim][render]") {
    Rig rig(105);
    const SimScene s2 = rig.renderer.prepare(rig.state, 2), s9 = rig.renderer.prepare(rig.state, 9);
    CHECK(s2.light_gain != s9.light_gain);
    const RenderedFrame f = rig.renderer.render(rig.scene, {0.0, 420.0}, 3);
    double cap_sum = 0, casing_sum = 0;
    long caps = 0, casing = 0;
    for (int v = 0; v < f.rgb.rows; v += 2)
        for (int u = 300; u < 980; u += 2) {
            const SurfaceKind k = surface_kind(f.surface(v, u));
            const int g = f.rgb.at<cv::Vec3b>(v, u)[1];
            if (k == SurfaceKind::CapTop) {
                cap_sum += g;
                ++caps;
            } else if (k == SurfaceKind::Casing) {
                casing_sum += g;
                ++casing;
            }
        }
    REQUIRE(caps > 1000);
    CHECK(cap_sum / caps > 2.5 * casing_sum / casing);
}

// A sensor's pixel integrates its area, so an edge between pixel centres
// shows as a pixel between the two sides' levels and is placed to a
// fraction of a pixel (the bins' width is measured on such edges). A
// point-sampled image moves an edge only by whole pixels.
TEST_CASE("Edges are area-sampled: a rim's edge moves with a sub-pixel step of the camera", "[sim][render]") {
    Rig rig(103);
    const SimCamera& c = rig.renderer.camera();
    const Bin& bin = rig.model.bins().front();
    const double cam_y = 0.5 * (bin.y0 + bin.y1);
    REQUIRE(bin.y1 - bin.y0 > 440.0); // the middle rows see no cross rim
    const double rim_z = c.height_mm - rig.model.scenario().rim_height_mm;
    // The mean column where the left rim's outer edge crosses halfway from
    // the floor's luminance to the rim top's, over the middle rows.
    const auto edge_column = [&](double cam_x, double& predicted) {
        const RenderedFrame f = rig.renderer.render(rig.scene, {cam_x, cam_y}, 11);
        predicted = c.cx + c.fx * (bin.x0 - cam_x) / rim_z;
        const int at = static_cast<int>(std::lround(predicted));
        cv::Mat1b gray;
        cv::cvtColor(f.rgb, gray, cv::COLOR_BGR2GRAY);
        double sum = 0.0;
        int rows = 0;
        for (int v = static_cast<int>(c.cy) - 190; v <= static_cast<int>(c.cy) + 190; ++v) {
            const uint8_t* g = gray.ptr<uint8_t>(v);
            double floor = 0.0, rim = 0.0;
            for (int k = 5; k <= 8; ++k) {
                floor += g[at - k] / 4.0;
                rim += g[at + k - 2] / 4.0;
            }
            REQUIRE(rim > floor + 30.0);
            const double half = 0.5 * (floor + rim);
            for (int u = at - 4; u < at + 3; ++u)
                if (g[u] < half && g[u + 1] >= half) {
                    sum += u + (half - g[u]) / (g[u + 1] - g[u]);
                    ++rows;
                    break;
                }
        }
        REQUIRE(rows > 300);
        return sum / rows;
    };
    double predicted0 = 0.0, predicted1 = 0.0;
    const double shift_px = 0.3, px_mm = rim_z / c.fx;
    const double at0 = edge_column(0.0, predicted0), at1 = edge_column(shift_px * px_mm, predicted1);
    INFO("edge at " << at0 << " then " << at1 << " px; predicted " << predicted0 << ", " << predicted1);
    CHECK(at0 == Approx(predicted0).margin(0.15));
    CHECK(at1 - at0 == Approx(-shift_px).margin(0.08));
}
