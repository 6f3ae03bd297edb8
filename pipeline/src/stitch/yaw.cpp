// The rig's yaw from the bins' long rims. Matched steps cannot tell a yawed
// camera from a carriage drifting across the bed (both turn a step along the
// rail into one with a sideways part); the rims can. They run along the bed,
// so each frame sees them as lines whose slope, after the roll and pitch are
// taken out, is the yaw alone: a drifting carriage moves a rim across the
// frame from stop to stop but never turns it.
#include "internal.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace capwatch::pipeline {
namespace {

struct RimPoint {
    double along, across; // bed offset from the optical centre (y, x), yaw not applied, mm
};

struct RimLine {
    double slope = 0.0, slope_sd = 0.0, rms_mm = 0.0;
    int points = 0;
};

// A robust straight line across = a + slope * along through one rim's points.
bool fit_line(std::vector<RimPoint> pts, double min_span_mm, RimLine& out) {
    for (int pass = 0; pass < 3; ++pass) {
        if (pts.size() < 20)
            return false;
        double sy = 0, sx = 0;
        for (const RimPoint& p : pts) {
            sy += p.along;
            sx += p.across;
        }
        const double my = sy / static_cast<double>(pts.size()), mx = sx / static_cast<double>(pts.size());
        double syy = 0, sxy = 0, lo = 1e9, hi = -1e9;
        for (const RimPoint& p : pts) {
            syy += (p.along - my) * (p.along - my);
            sxy += (p.along - my) * (p.across - mx);
            lo = std::min(lo, p.along);
            hi = std::max(hi, p.along);
        }
        if (hi - lo < min_span_mm || syy <= 0)
            return false;
        const double slope = sxy / syy, icpt = mx - slope * my;
        double sq = 0;
        for (const RimPoint& p : pts) {
            const double r = p.across - icpt - slope * p.along;
            sq += r * r;
        }
        const double rms = std::sqrt(sq / static_cast<double>(pts.size()));
        out = {slope, rms / std::sqrt(syy), rms, static_cast<int>(pts.size())};
        // Drop points off the line (a corner, a cap leaning on the rim) and fit again.
        const double keep = std::max(1.0, 2.5 * rms);
        std::vector<RimPoint> kept;
        for (const RimPoint& p : pts)
            if (std::abs(p.across - icpt - slope * p.along) <= keep)
                kept.push_back(p);
        if (kept.size() == pts.size())
            break;
        pts = std::move(kept);
    }
    return true;
}

} // namespace

YawFit fit_yaw_from_rims(std::span<const Frame> frames, const PinholeCamera& cam, double casing_depth_mm) {
    YawFit out;
    const double unit = cam.depth_unit_mm;
    // In reported depth: a rim stands 20 mm or more above the casing, the
    // floor beside the bins lies 100 mm or more below it.
    const double high_below = casing_depth_mm - 20.0, floor_beyond = casing_depth_mm + 100.0;
    const cv::Matx33d to_bed = cam.tilt.t();
    const int kRowStride = 4, kMaxGapPx = 6;
    std::vector<RimLine> lines;
    for (const Frame& frame : frames) {
        std::vector<RimPoint> side[2];
        for (int v = kRowStride / 2; v < cam.height; v += kRowStride) {
            const uint16_t* row = frame.depth.ptr<uint16_t>(v);
            for (int s = 0; s < 2; ++s) {
                // From the frame's edge inward: floor, then the rim's top.
                // Anything else first (casing, a wall's face) and the row
                // holds no rim edge.
                const int step = s == 0 ? 1 : -1;
                const int u_end = static_cast<int>(cam.cx);
                int last_floor = -1;
                for (int u = s == 0 ? 0 : cam.width - 1; s == 0 ? u < u_end : u > u_end; u += step) {
                    const double z = row[u] * unit;
                    if (row[u] == 0)
                        continue;
                    if (z > floor_beyond) {
                        last_floor = u;
                        continue;
                    }
                    if (z < high_below && last_floor >= 0 && std::abs(u - last_floor) <= kMaxGapPx) {
                        // The rim top's depth a few pixels in, where fattening does not reach.
                        double z_top = 0;
                        int n = 0;
                        for (int k = 2; k <= 5; ++k) {
                            const int uu = u + step * k;
                            if (uu >= 0 && uu < cam.width && row[uu] != 0 && row[uu] * unit < high_below) {
                                z_top += row[uu] * unit;
                                ++n;
                            }
                        }
                        if (n >= 2) {
                            const double edge_u = 0.5 * (u + last_floor);
                            const double zt = z_top / n / cam.depth_scale;
                            const cv::Vec3d p = to_bed * cv::Vec3d((edge_u - cam.cx) / cam.fx * zt,
                                                                   (v - cam.cy) / cam.fy * zt, zt);
                            side[s].push_back({p[1], p[0]});
                        }
                    }
                    break;
                }
            }
        }
        // A rim line must run a good part of the frame's length.
        const double min_span_mm = 0.3 * cam.height * cam.mm_per_px_y();
        for (auto& pts : side) {
            RimLine line;
            if (fit_line(std::move(pts), min_span_mm, line))
                lines.push_back(line);
        }
    }
    constexpr int kMinLines = 4;
    if (lines.size() < static_cast<size_t>(kMinLines)) {
        out.note = "too few straight rims in view to find the yaw (" + std::to_string(lines.size()) + " lines)";
        return out;
    }
    // Lines that disagree with the median (a rim seen across a bin's end,
    // a frame with a cap on its rim) are left out; the rest are averaged.
    std::vector<double> slopes;
    for (const RimLine& l : lines)
        slopes.push_back(l.slope);
    std::nth_element(slopes.begin(), slopes.begin() + static_cast<long>(slopes.size() / 2), slopes.end());
    const double median = slopes[slopes.size() / 2];
    double w_sum = 0, ws_sum = 0, rms_sum = 0;
    int used = 0;
    for (const RimLine& l : lines) {
        const double sd = std::max(l.slope_sd, 1e-5);
        if (std::abs(l.slope - median) > std::max(3.0 * sd, 0.0015))
            continue;
        const double w = 1.0 / (sd * sd);
        w_sum += w;
        ws_sum += w * l.slope;
        rms_sum += l.rms_mm;
        ++used;
    }
    if (used < kMinLines) {
        out.note = "the rims disagree about the yaw (" + std::to_string(used) + " of " +
                   std::to_string(lines.size()) + " lines agree)";
        return out;
    }
    // A rim along the bed (across = const) seen by a camera yawed by w reads
    // across = -tan(w) * along.
    constexpr double kDeg = 180.0 / 3.14159265358979323846;
    out.ok = true;
    out.yaw_deg = -std::atan(ws_sum / w_sum) * kDeg;
    out.yaw_sd_deg = kDeg / std::sqrt(w_sum);
    out.lines_used = used;
    out.rms_mm = rms_sum / used;
    return out;
}

} // namespace capwatch::pipeline
