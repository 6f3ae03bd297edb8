#include "capwatch/sim/bed_model.h"

#include "capwatch/sim/noise.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace capwatch::sim {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
constexpr double kTwoPi = 6.283185307179586;

double smoothstep(double e0, double e1, double x) {
    const double t = std::clamp((x - e0) / (e1 - e0), 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

// Stream ids keep unrelated draws independent of each other, so adding a
// knob to one part of the model does not reshuffle another.
enum Stream : uint64_t { kPopulation = 1, kCasing = 2, kRail = 3, kClumps = 4, kSpecks = 5 };

} // namespace

BedScenario scenario_preset(const std::string& name) {
    BedScenario s;
    if (name == "default")
        return s;
    if (name == "dense") {
        s.flush_caps = 720;
        s.cluster_share = 0.8;
        s.cluster_mean_size = 6.0;
        s.depth_noise_scale = 1.5;
        s.depth_hole_blobs = 12.0;
        s.image_noise_dn = 2.5;
        s.illumination_drift = 0.1;
        s.casing_relief_mm = 2.5;
        s.rail_sigma_mm = 0.35;
        return s;
    }
    std::string known;
    for (const auto& n : scenario_preset_names())
        known += (known.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown simulator scenario '" + name + "' (known: " + known + ")");
}

std::vector<std::string> scenario_preset_names() { return {"default", "dense"}; }

double CapState::height_at(double x, double y) const {
    const double dx = x - x_mm, dy = y - y_mm;
    const double r = radius_mm();
    const double a = r * (1.0 + elongation), b = r / (1.0 + elongation);
    if (dx * dx + dy * dy > a * a)
        return -1.0;
    const double c = std::cos(orientation_rad), s = std::sin(orientation_rad);
    const double xp = dx * c + dy * s, yp = -dx * s + dy * c;
    const double q2 = (xp * xp) / (a * a) + (yp * yp) / (b * b);
    if (q2 > 1.0)
        return -1.0;
    return edge_mm + (top_mm - edge_mm) * std::sqrt(1.0 - q2);
}

cv::Vec3f CapState::normal_at(double x, double y) const {
    const double dx = x - x_mm, dy = y - y_mm;
    const double r = radius_mm();
    const double a = r * (1.0 + elongation), b = r / (1.0 + elongation);
    const double c = std::cos(orientation_rad), s = std::sin(orientation_rad);
    const double xp = dx * c + dy * s, yp = -dx * s + dy * c;
    const double q2 = std::min(0.9975, (xp * xp) / (a * a) + (yp * yp) / (b * b));
    const double dome = top_mm - edge_mm;
    const double root = std::sqrt(1.0 - q2);
    const double gxp = -dome * xp / (a * a) / root, gyp = -dome * yp / (b * b) / root;
    const double gx = gxp * c - gyp * s, gy = gxp * s + gyp * c;
    const cv::Vec3f n(static_cast<float>(-gx), static_cast<float>(-gy), 1.0f);
    return n / cv::norm(n);
}

double BedModel::CapLife::diameter(double t) const { return final_d / (1.0 + std::exp(-rate * (t - mid_h))); }

BedModel::BedModel(const BedScenario& scenario) : m_scenario(scenario) {
    if (scenario.bin_count < 1 || scenario.bin_count > 8)
        throw std::invalid_argument("simulator: bin_count must be 1..8");
    if (scenario.flush_caps < 0 || scenario.flush_caps > 5000)
        throw std::invalid_argument("simulator: flush_caps must be 0..5000");
    build_bins();
    build_casing();
    build_population();
}

void BedModel::build_bins() {
    const auto& s = m_scenario;
    const double total = s.bin_count * s.bin_outer_y_mm + (s.bin_count - 1) * s.bin_gap_mm;
    double y = s.bins_center_y_mm - 0.5 * total;
    for (int i = 0; i < s.bin_count; ++i) {
        Bin b{};
        b.x0 = -0.5 * s.bin_outer_x_mm;
        b.x1 = 0.5 * s.bin_outer_x_mm;
        b.y0 = y;
        b.y1 = y + s.bin_outer_y_mm;
        b.inner_x0 = b.x0 + s.rim_thickness_mm;
        b.inner_x1 = b.x1 - s.rim_thickness_mm;
        b.inner_y0 = b.y0 + s.rim_thickness_mm;
        b.inner_y1 = b.y1 - s.rim_thickness_mm;
        m_bins.push_back(b);
        y += s.bin_outer_y_mm + s.bin_gap_mm;
    }
}

void BedModel::build_casing() {
    const auto& s = m_scenario;
    m_grid_x0 = m_bins.front().x0 - 2.0;
    m_grid_y0 = m_bins.front().y0 - 2.0;
    const int w = static_cast<int>(std::ceil(m_bins.front().x1 - m_bins.front().x0)) + 5;
    const int h = static_cast<int>(std::ceil(m_bins.back().y1 - m_bins.front().y0)) + 5;
    const uint64_t seed = mix64(s.seed, kCasing);

    // Relief: smooth undulation plus clumps of casing a few mm high.
    m_relief.create(h, w);
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c)
            m_relief(r, c) = static_cast<float>(s.casing_relief_mm * fbm((m_grid_x0 + c) / 45.0,
                                                                          (m_grid_y0 + r) / 45.0, 4, seed));
    Rng clumps(mix64(s.seed, kClumps));
    const double area_m2 = (w * h) * 1e-6;
    const int n_clumps = static_cast<int>(s.clump_density_per_m2 * area_m2);
    for (int i = 0; i < n_clumps; ++i) {
        const double cx = clumps.uniform(0, w), cy = clumps.uniform(0, h);
        const double rad = s.clump_radius_mm * clumps.uniform(0.6, 1.5);
        const double ht = s.clump_height_mm * clumps.uniform(0.4, 1.4);
        const int r0 = std::max(0, static_cast<int>(cy - 2.5 * rad)), r1 = std::min(h, static_cast<int>(cy + 2.5 * rad) + 1);
        const int c0 = std::max(0, static_cast<int>(cx - 2.5 * rad)), c1 = std::min(w, static_cast<int>(cx + 2.5 * rad) + 1);
        for (int r = r0; r < r1; ++r)
            for (int c = c0; c < c1; ++c) {
                const double d2 = ((c - cx) * (c - cx) + (r - cy) * (r - cy)) / (rad * rad);
                m_relief(r, c) = std::max(m_relief(r, c),
                                          static_cast<float>(m_relief(r, c) * 0.3 + ht * std::exp(-1.2 * d2 * d2)));
            }
    }

    // Albedo at 0.5 mm: brown peat, moist darker patches, drier clump tops
    // and white specks of lime.
    m_albedo.create(2 * h, 2 * w);
    const uint64_t tex = mix64(seed, 77);
    for (int r = 0; r < 2 * h; ++r) {
        for (int c = 0; c < 2 * w; ++c) {
            const double x = m_grid_x0 + 0.5 * c, y = m_grid_y0 + 0.5 * r;
            const float fine = fbm(x / 2.5, y / 2.5, 3, tex);
            const float patch = fbm(x / 35.0, y / 35.0, 3, mix64(tex, 1));
            const float lift = 0.05f * m_relief(std::min(h - 1, r / 2), std::min(w - 1, c / 2));
            const float k = 1.0f + 0.35f * fine + 0.25f * patch + lift;
            m_albedo(r, c) = cv::Vec3f(0.17f * k, 0.22f * k, 0.29f * k);
        }
    }
    Rng specks(mix64(s.seed, kSpecks));
    const int n_specks = static_cast<int>(24000.0 * area_m2);
    for (int i = 0; i < n_specks; ++i) {
        const double cx = specks.uniform(0, 2 * w), cy = specks.uniform(0, 2 * h);
        const double rad = specks.uniform(0.8, 2.6); // half-mm cells
        const float bright = static_cast<float>(specks.uniform(0.45, 0.75));
        for (int r = std::max(0, int(cy - rad)); r < std::min(2 * h, int(cy + rad) + 1); ++r)
            for (int c = std::max(0, int(cx - rad)); c < std::min(2 * w, int(cx + rad) + 1); ++c)
                if ((c - cx) * (c - cx) + (r - cy) * (r - cy) <= rad * rad)
                    m_albedo(r, c) = cv::Vec3f(bright * 0.92f, bright * 0.96f, bright);
    }
    // Heights are above the casing's mean surface, which is what a camera
    // height is measured to (the relief and the clumps stand 0.6 mm above
    // their base on average: with that base as zero, the casing read 0.6 mm
    // nearer than the reported height, and the rig solve took it for a depth
    // scale 0.08 % short).
    m_relief -= cv::mean(m_relief)[0];
}

void BedModel::build_population() {
    const auto& s = m_scenario;
    Rng rng(mix64(s.seed, kPopulation));
    const int n = s.flush_caps;
    std::vector<CapLife> planned;
    planned.reserve(static_cast<size_t>(n));
    for (int i = 0; i < n; ++i) {
        CapLife c{};
        c.pin_h = s.pin_window_h * std::pow(rng.uniform(), 1.25); // more pins early in the flush
        double d;
        do {
            d = rng.normal(s.final_diameter_mean_mm, s.final_diameter_sd_mm);
        } while (d < s.final_diameter_min_mm || d > s.final_diameter_max_mm);
        c.final_d = d;
        c.rate = std::max(0.03, rng.normal(s.growth_rate_per_h, s.growth_rate_sd));
        c.mid_h = c.pin_h + std::log(c.final_d / s.pin_diameter_mm - 1.0) / c.rate;
        c.pick_h = kInf;
        if (s.picking) {
            const double threshold = std::min(s.pick_diameter_mm * rng.uniform(0.95, 1.08), 0.96 * c.final_d);
            for (double t = s.picking_first_h; t < 2000.0; t += s.picking_interval_h)
                if (t > c.pin_h && c.diameter(t) >= threshold) {
                    c.pick_h = t;
                    break;
                }
        } else {
            rng.uniform();
        }
        c.elongation = rng.uniform(0.0, 0.06);
        c.orientation = rng.uniform(0.0, kTwoPi);
        const float tone = static_cast<float>(rng.uniform(-0.035, 0.035));
        const float warm = static_cast<float>(rng.uniform(0.0, 0.04));
        c.albedo = cv::Vec3f(0.80f + tone - warm, 0.86f + tone, 0.90f + tone);
        planned.push_back(c);
    }
    std::sort(planned.begin(), planned.end(), [](const CapLife& a, const CapLife& b) { return a.pin_h < b.pin_h; });

    // Largest diameter of a while both are alive (diameters only grow).
    auto coexist_radii = [](const CapLife& a, const CapLife& b, double& ra, double& rb) {
        const double start = std::max(a.pin_h, b.pin_h);
        const double end = std::min(a.pick_h, b.pick_h);
        if (start >= end)
            return false;
        const double t = std::isinf(end) ? 1e4 : end;
        ra = 0.5 * a.diameter(t);
        rb = 0.5 * b.diameter(t);
        return true;
    };
    // Touching caps in a cluster may overlap (the taller one hides part of
    // the lower one); caps of different clusters at most touch.
    constexpr double kClusterMinSpacing = 0.76, kClusterMaxSpacing = 0.92, kLooseMinSpacing = 0.93;
    std::vector<int> group_of;
    auto fits = [&](const CapLife& cand, int group) {
        const double rmax = 0.5 * cand.diameter(std::isinf(cand.pick_h) ? 1e4 : cand.pick_h);
        bool inside = false;
        for (const Bin& b : m_bins)
            if (cand.x - rmax > b.inner_x0 + 2 && cand.x + rmax < b.inner_x1 - 2 && cand.y - rmax > b.inner_y0 + 2 &&
                cand.y + rmax < b.inner_y1 - 2)
                inside = true;
        if (!inside)
            return false;
        for (size_t j = 0; j < m_caps.size(); ++j) {
            double ra, rb;
            if (!coexist_radii(cand, m_caps[j], ra, rb))
                continue;
            const double d = std::hypot(cand.x - m_caps[j].x, cand.y - m_caps[j].y);
            const double k = (group >= 0 && group_of[j] == group) ? kClusterMinSpacing : kLooseMinSpacing;
            if (d < k * (ra + rb))
                return false;
        }
        return true;
    };
    auto random_spot = [&](CapLife& c) {
        const Bin& b = m_bins[static_cast<size_t>(rng.next() % m_bins.size())];
        c.x = rng.uniform(b.inner_x0, b.inner_x1);
        c.y = rng.uniform(b.inner_y0, b.inner_y1);
    };

    int next_group = 0;
    size_t i = 0;
    while (i < planned.size()) {
        int size = 1;
        if (rng.uniform() < s.cluster_share)
            size = 2 + rng.poisson(std::max(0.0, s.cluster_mean_size - 2.0));
        const int group = next_group++;
        std::vector<size_t> members;
        for (int k = 0; k < size && i < planned.size(); ++k, ++i) {
            CapLife c = planned[i];
            bool placed = false;
            int my_group = size > 1 ? group : -1;
            // Next to a member of its cluster first; failing that, anywhere.
            for (int attempt = 0; attempt < 60 && !placed && !members.empty(); ++attempt) {
                const CapLife& anchor = m_caps[members[static_cast<size_t>(rng.next() % members.size())]];
                double ra = 0.5 * anchor.final_d, rb = 0.5 * c.final_d;
                coexist_radii(anchor, c, ra, rb);
                const double dist = (ra + rb) * rng.uniform(kClusterMinSpacing + 0.02, kClusterMaxSpacing);
                const double ang = rng.uniform(0, kTwoPi);
                c.x = anchor.x + dist * std::cos(ang);
                c.y = anchor.y + dist * std::sin(ang);
                placed = fits(c, my_group);
            }
            if (!placed && !members.empty())
                my_group = next_group++; // starts a cluster of its own
            for (int attempt = 0; attempt < 250 && !placed; ++attempt) {
                random_spot(c);
                placed = fits(c, my_group);
            }
            if (!placed)
                continue; // no room left on the bed: this pin never makes it
            c.id = static_cast<int>(m_caps.size()) + 1;
            m_caps.push_back(c);
            group_of.push_back(my_group);
            if (my_group == group)
                members.push_back(m_caps.size() - 1);
        }
    }
}

CapState BedModel::cap_state(const CapLife& cap, double t) const {
    CapState c;
    c.id = cap.id;
    c.x_mm = cap.x;
    c.y_mm = cap.y;
    c.diameter_mm = cap.diameter(t);
    const double maturity = c.diameter_mm / cap.final_d;
    // Buttons are nearly as tall as wide; caps flatten as they open, which
    // is the maturity cue (height over diameter falls).
    const double tall = m_scenario.cap_height_scale;
    c.top_mm = tall * (c.diameter_mm * (0.80 - 0.25 * smoothstep(0.75, 1.0, maturity)) + 2.0);
    const double dome = tall * 0.5 * c.diameter_mm * (0.85 - 0.40 * smoothstep(0.7, 1.0, maturity));
    c.edge_mm = std::max(0.6, c.top_mm - dome);
    c.elongation = cap.elongation;
    c.orientation_rad = cap.orientation;
    c.albedo = cap.albedo * static_cast<float>(1.0 - 0.07 * smoothstep(0.8, 1.0, maturity));
    return c;
}

BedState BedModel::state_at(double time_h) const {
    BedState st;
    st.time_h = time_h;
    for (const CapLife& c : m_caps)
        if (time_h >= c.pin_h && time_h < c.pick_h)
            st.caps.push_back(cap_state(c, time_h));
    return st;
}

std::vector<int> BedModel::harvested_between(double from_h, double to_h) const {
    std::vector<int> ids;
    for (const CapLife& c : m_caps)
        if (c.pick_h > from_h && c.pick_h <= to_h && c.pin_h <= from_h)
            ids.push_back(c.id);
    return ids;
}

bool BedModel::on_casing(double x, double y) const {
    for (const Bin& b : m_bins)
        if (x >= b.inner_x0 && x < b.inner_x1 && y >= b.inner_y0 && y < b.inner_y1)
            return true;
    return false;
}

bool BedModel::on_rim(double x, double y) const {
    for (const Bin& b : m_bins)
        if (x >= b.x0 && x < b.x1 && y >= b.y0 && y < b.y1)
            return !on_casing(x, y);
    return false;
}

double BedModel::casing_height(double x, double y) const {
    const double gx = x - m_grid_x0, gy = y - m_grid_y0;
    const int c = static_cast<int>(std::floor(gx)), r = static_cast<int>(std::floor(gy));
    if (c < 0 || r < 0 || c + 1 >= m_relief.cols || r + 1 >= m_relief.rows)
        return 0.0;
    const double ax = gx - c, ay = gy - r;
    const double top = m_relief(r, c) + ax * (m_relief(r, c + 1) - m_relief(r, c));
    const double bot = m_relief(r + 1, c) + ax * (m_relief(r + 1, c + 1) - m_relief(r + 1, c));
    return top + ay * (bot - top);
}

cv::Vec3f BedModel::casing_albedo(double x, double y) const {
    const double gx = 2.0 * (x - m_grid_x0) - 0.5, gy = 2.0 * (y - m_grid_y0) - 0.5;
    const int c = std::clamp(static_cast<int>(std::floor(gx)), 0, m_albedo.cols - 2);
    const int r = std::clamp(static_cast<int>(std::floor(gy)), 0, m_albedo.rows - 2);
    const float ax = static_cast<float>(std::clamp(gx - c, 0.0, 1.0)), ay = static_cast<float>(std::clamp(gy - r, 0.0, 1.0));
    const cv::Vec3f top = m_albedo(r, c) + ax * (m_albedo(r, c + 1) - m_albedo(r, c));
    const cv::Vec3f bot = m_albedo(r + 1, c) + ax * (m_albedo(r + 1, c + 1) - m_albedo(r + 1, c));
    return top + ay * (bot - top);
}

double BedModel::ground_height(double x, double y) const {
    if (on_casing(x, y))
        return casing_height(x, y);
    if (on_rim(x, y))
        return m_scenario.rim_height_mm;
    return -m_scenario.floor_below_casing_mm;
}

double BedModel::surface_height(const BedState& state, double x, double y, int* cap_id) const {
    return surface_height(std::span<const CapState>(state.caps), x, y, cap_id);
}

double BedModel::surface_height(std::span<const CapState> caps, double x, double y, int* cap_id) const {
    double best = ground_height(x, y);
    int id = 0;
    for (const CapState& c : caps) {
        const double h = c.height_at(x, y);
        if (h >= 0.0 && h > best) {
            best = h;
            id = c.id;
        }
    }
    if (cap_id)
        *cap_id = id;
    return best;
}

cv::Point2d BedModel::true_camera_position(double rail_mm, int scan_index) const {
    const auto& s = m_scenario;
    Rng r(mix64(mix64(s.seed, kRail), mix64(static_cast<uint64_t>(scan_index),
                                            static_cast<uint64_t>(std::llround(rail_mm * 1000.0)))));
    const double phase = static_cast<double>(mix64(s.seed, kRail) % 6283) / 1000.0;
    const double x = s.rail_x_drift_mm_per_m * rail_mm / 1000.0 +
                     s.rail_x_wobble_mm * std::sin(kTwoPi * rail_mm / 350.0 + phase) + r.normal(0.0, 0.05);
    const double y = rail_mm * (1.0 + s.rig.rail_scale_error) + r.normal(0.0, s.rail_sigma_mm);
    return {x, y};
}

} // namespace capwatch::sim
