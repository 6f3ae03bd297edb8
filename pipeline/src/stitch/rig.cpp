// The rig solve's two measurements: the casing plane in every frame's depth
// (roll, pitch, the depth to the casing) and the rail positions on a line
// (the carriage's drift, the rail's scale).
#include "internal.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

namespace capwatch::pipeline {

CasingPlane fit_casing_plane(std::span<const Frame> frames, const cv::Rect& band, const PinholeCamera& cam,
                             const StitchConfig& cfg) {
    CasingPlane out;
    // A sparse grid of samples is plenty for three unknowns: 8 px apart on
    // the ZED's 1280 px (~8,000 a frame), closer on smaller frames.
    const int kStridePx = std::clamp(cam.width / 160, 2, 8);
    struct Sample {
        cv::Vec3d f; // ((u - cx)/fx, (v - cy)/fy, 1)
        double z;    // reported depth, mm
    };
    std::vector<Sample> samples;
    const double unit = cam.depth_unit_mm;
    // Anything a generous rig error could put at a plausible height.
    const double z_lo = 0.9 * (cam.height_mm - cfg.max_height_mm), z_hi = 1.1 * (cam.height_mm - cfg.min_height_mm);
    for (const Frame& frame : frames)
        for (int v = band.y + kStridePx / 2; v < band.y + band.height; v += kStridePx) {
            const uint16_t* row = frame.depth.ptr<uint16_t>(v);
            for (int u = band.x + kStridePx / 2; u < band.x + band.width; u += kStridePx) {
                const double z = row[u] * unit;
                if (row[u] && z >= z_lo && z <= z_hi)
                    samples.push_back({{(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0}, z});
            }
        }
    constexpr size_t kMinSamples = 1000;
    if (samples.size() < kMinSamples) {
        out.note = "too little depth to find the casing (" + std::to_string(samples.size()) + " samples)";
        return out;
    }
    // Start from the farthest strong peak of depth within 10 % of the
    // reported height (1 mm bins, summed over 9: the casing's relief and
    // clumps spread it): the casing is the lowest surface of the bed, but
    // not always the commonest. A dense flush of opened caps has flat tops
    // at one height over more of the bed than the casing shows between
    // them (measured: a peak 24 mm up, and the plane put there). Rims stand
    // above the casing; the floor beside the bins lies 300 mm below it,
    // outside the range.
    const double m_lo = 0.9 * cam.height_mm;
    const int bins = static_cast<int>(std::ceil(0.2 * cam.height_mm)) + 1;
    std::vector<double> hist(static_cast<size_t>(bins), 0.0);
    // (From the middle of the view only: a tilt spreads the casing's depth
    // across the frame, 12 mm at 1 deg, but hardly within 0.1 of the axis.)
    for (const Sample& s : samples) {
        const int b = static_cast<int>(s.z - m_lo);
        if (b >= 0 && b < bins && std::abs(s.f[0]) < 0.1 && std::abs(s.f[1]) < 0.1)
            hist[static_cast<size_t>(b)] += 1.0;
    }
    std::vector<double> smooth(static_cast<size_t>(bins), 0.0);
    double strongest = 0.0;
    for (int b = 0; b < bins; ++b) {
        for (int k = std::max(0, b - 4); k <= std::min(bins - 1, b + 4); ++k)
            smooth[static_cast<size_t>(b)] += hist[static_cast<size_t>(k)];
        strongest = std::max(strongest, smooth[static_cast<size_t>(b)]);
    }
    // The farthest local maximum at least a third as strong as the strongest.
    int peak = 0;
    for (int b = bins - 1; b >= 0; --b) {
        const double here = smooth[static_cast<size_t>(b)];
        const bool local_max = (b == 0 || here >= smooth[static_cast<size_t>(b - 1)]) &&
                               (b + 1 == bins || here >= smooth[static_cast<size_t>(b + 1)]);
        if (local_max && here >= strongest / 3.0 && here > 0.0) {
            peak = b;
            break;
        }
    }
    cv::Vec3d c(0.0, 0.0, 1.0 / (m_lo + peak + 0.5));
    // Least squares on the inliers, with the band narrowing on the near
    // side only: everything nearer than the casing (caps, rims) is one-sided,
    // and a first plane pulled up by young caps must not lose the casing
    // beyond it. 12 mm holds a 1 deg tilt across the view before the first
    // fit; 3 mm keeps the casing's relief and drops caps (a rim stands at
    // least 3 mm up). The depth noise must be well inside 3 mm (the ZED's
    // ~1.3 mm at 1280 px): at a quarter of the resolution (5 mm) the
    // trimmed fit holds on to its first tilt (measured: 1 deg read as 0.45).
    size_t inliers = 0;
    constexpr std::array<double, 8> kNearMm{12.0, 10.0, 8.0, 6.0, 4.0, 3.0, 3.0, 3.0};
    for (size_t pass = 0; pass < kNearMm.size(); ++pass) {
        const double tol_mm = kNearMm[pass];
        // One-sided at first; the last passes are even (a one-sided band
        // would keep the far side of a tilt and drop the near one).
        const double far_mm = pass < 4 ? std::max(tol_mm, 6.0) : tol_mm;
        cv::Matx33d a = cv::Matx33d::zeros();
        cv::Vec3d b(0, 0, 0);
        inliers = 0;
        for (const Sample& s : samples) {
            const double q = c.dot(s.f);
            const double r = q > 0.0 ? s.z - 1.0 / q : -1e9; // > 0: farther than the plane
            if (r < -tol_mm || r > far_mm)
                continue;
            a += s.f * s.f.t();
            b += s.f * (1.0 / s.z);
            ++inliers;
        }
        if (inliers < kMinSamples) {
            out.note = "no plane of casing in the depth (" + std::to_string(inliers) + " samples within " +
                       std::to_string(static_cast<int>(tol_mm)) + " mm)";
            return out;
        }
        c = a.solve(b, cv::DECOMP_CHOLESKY);
    }
    double sq = 0.0;
    for (const Sample& s : samples) {
        const double q = c.dot(s.f);
        const double r = q > 0.0 ? s.z - 1.0 / q : 1e9;
        if (std::abs(r) <= kNearMm.back())
            sq += r * r;
    }
    out.ok = true;
    out.distance_mm = 1.0 / cv::norm(c);
    out.normal = c * out.distance_mm;
    out.rms_mm = std::sqrt(sq / static_cast<double>(inliers));
    out.samples = static_cast<int>(inliers);
    return out;
}

LineSolve solve_positions_on_line(std::span<const double> reported, std::span<const double> step,
                                  std::span<const uint8_t> use_step, double rail_sigma_mm, double match_sigma_mm,
                                  double slope_prior, double slope_sigma) {
    const int n = static_cast<int>(reported.size());
    LineSolve out;
    if (n == 0)
        return out;
    // Normal equations of the positions and the slope (unknown n): small
    // (18 x 18 for a scan), so a dense Cholesky is the simple way.
    const double wr = 1.0 / (rail_sigma_mm * rail_sigma_mm);
    const double wm = 1.0 / (match_sigma_mm * match_sigma_mm);
    const double ws = 1.0 / (slope_sigma * slope_sigma);
    cv::Mat1d a(n + 1, n + 1, 0.0), b(n + 1, 1, 0.0);
    for (int i = 0; i < n; ++i) {
        const double r = reported[static_cast<size_t>(i)];
        a(i, i) += wr;
        a(i, n) -= wr * r;
        a(n, i) -= wr * r;
        a(n, n) += wr * r * r;
    }
    for (int i = 0; i + 1 < n; ++i) {
        if (!use_step[static_cast<size_t>(i)])
            continue;
        const double st = step[static_cast<size_t>(i)];
        a(i, i) += wm;
        a(i + 1, i + 1) += wm;
        a(i, i + 1) -= wm;
        a(i + 1, i) -= wm;
        b(i) -= wm * st;
        b(i + 1) += wm * st;
    }
    a(n, n) += ws;
    b(n) += ws * slope_prior;
    cv::Mat1d x;
    cv::solve(a, b, x, cv::DECOMP_CHOLESKY);
    out.position_mm.assign(x.begin(), x.begin() + n);
    out.slope = x(n);
    const cv::Mat1d cov = a.inv(cv::DECOMP_CHOLESKY);
    out.slope_sd = std::sqrt(std::max(0.0, cov(n, n)));
    return out;
}

std::string rig_concern(const RigSolve& rig, const RigSolve* previous, const RigGate& gate) {
    if (!rig.solved)
        return "rig not solved: " + rig.note;
    char buf[160];
    std::string out = rig.carried ? rig.note : "";
    auto add = [&](const char* text) { out += (out.empty() ? "" : "; ") + std::string(text); };
    if (rig.plane_rms_mm > gate.max_plane_rms_mm) {
        std::snprintf(buf, sizeof buf, "casing %.2f mm about its plane (bound %.2f)", rig.plane_rms_mm,
                      gate.max_plane_rms_mm);
        add(buf);
    }
    if (rig.step_rms_mm > gate.max_step_rms_mm) {
        std::snprintf(buf, sizeof buf, "matched steps %.2f mm about the positions (bound %.2f)", rig.step_rms_mm,
                      gate.max_step_rms_mm);
        add(buf);
    }
    if (std::abs(rig.bin_width_residual_mm) > gate.max_bin_width_residual_mm) {
        std::snprintf(buf, sizeof buf, "the bins read %.1f mm wide, %+.1f mm from the known width (bound %.1f): "
                      "camera.height_mm or stitch.bin_width_mm is off", rig.bin_width_mm, rig.bin_width_residual_mm,
                      gate.max_bin_width_residual_mm);
        add(buf);
    }
    if (previous && previous->solved && !rig.carried) {
        const double tilt = std::max(std::abs(rig.roll_deg - previous->roll_deg), std::abs(rig.pitch_deg - previous->pitch_deg));
        if (tilt > gate.max_tilt_change_deg) {
            std::snprintf(buf, sizeof buf, "tilt moved %.2f deg since the last scan (bound %.2f)", tilt,
                          gate.max_tilt_change_deg);
            add(buf);
        }
        const double scale = std::abs(rig.depth_scale - previous->depth_scale);
        if (scale > gate.max_depth_scale_change) {
            std::snprintf(buf, sizeof buf, "depth scale moved %.4f since the last scan (bound %.4f)", scale,
                          gate.max_depth_scale_change);
            add(buf);
        }
        const double drift = std::abs(rig.drift_mm_per_m - previous->drift_mm_per_m);
        if (drift > gate.max_drift_change_mm_per_m) {
            std::snprintf(buf, sizeof buf, "drift moved %.1f mm/m since the last scan (bound %.1f)", drift,
                          gate.max_drift_change_mm_per_m);
            add(buf);
        }
    }
    return out;
}

} // namespace capwatch::pipeline
