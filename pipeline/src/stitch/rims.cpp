// The rig's yaw and scale from the bins' side rims.
//
// Yaw: matched steps cannot tell a yawed camera from a carriage drifting
// across the bed (both turn a step along the rail into one with a sideways
// part); the rims can. They run along the bed, so each frame sees them as
// lines whose slope, after the roll and pitch are taken out, is the yaw
// alone: a drifting carriage moves a rim across the frame from stop to stop
// but never turns it.
//
// Scale: a bigger world looks the same to the depth, the reported height
// and the rail together (solve_scale(), stitch.cpp); one length on the bed
// known at install, the bins' width across the rail, pins it. Both rims are
// in every frame, so the width is measured frame by frame, free of the stitch.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace capwatch::pipeline {
using detail::median_of;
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

// Each row's outer top edge of the two side rims, found in the depth: from
// the frame's edge inward, floor, then the rim's top, with no more than
// `max_gap_px` without depth between them. Anything else first (casing, a
// wall's face) and the row holds no rim edge on that side. (Beside the rim
// on the second camera's side lies its occlusion shadow: ~20 px of floor
// without depth, at 63 mm of baseline and a floor 300 mm below.)
struct RimEdge {
    int v = 0, side = 0;   // side 0: from u = 0 inward, 1: from the far edge
    int u_floor = 0;       // last floor pixel, and the first rim pixel after it
    int u_rim = 0;
    int rim_run = 0;       // pixels of rim-top depth from u_rim inward (up to 40)
    double z_top = 0.0;    // the rim top's reported depth a few pixels in, mm
};

std::vector<RimEdge> find_rim_edges(const Frame& frame, const PinholeCamera& cam, double casing_depth_mm,
                                    int max_gap_px) {
    const double unit = cam.depth_unit_mm;
    // In reported depth: a rim stands 20 mm or more above the casing, the
    // floor beside the bins lies 100 mm or more below it.
    const double high_below = casing_depth_mm - 20.0, floor_beyond = casing_depth_mm + 100.0;
    constexpr int kRowStride = 4;
    std::vector<RimEdge> out;
    for (int v = kRowStride / 2; v < cam.height; v += kRowStride) {
        const uint16_t* row = frame.depth.ptr<uint16_t>(v);
        for (int s = 0; s < 2; ++s) {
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
                if (z < high_below && last_floor >= 0 && std::abs(u - last_floor) <= max_gap_px) {
                    // A few pixels in, where fattening does not reach.
                    double z_top = 0;
                    int n = 0;
                    for (int k = 2; k <= 5; ++k) {
                        const int uu = u + step * k;
                        if (uu >= 0 && uu < cam.width && row[uu] != 0 && row[uu] * unit < high_below) {
                            z_top += row[uu] * unit;
                            ++n;
                        }
                    }
                    int run = 0;
                    for (int uu = u; run < 40 && uu >= 0 && uu < cam.width && row[uu] != 0 &&
                                     row[uu] * unit < high_below;
                         uu += step)
                        ++run;
                    if (n >= 2)
                        out.push_back({v, s, last_floor, u, run, z_top / n});
                }
                break;
            }
        }
    }
    return out;
}

} // namespace

YawFit fit_yaw_from_rims(std::span<const Frame> frames, const PinholeCamera& cam, double casing_depth_mm) {
    YawFit out;
    const cv::Matx33d to_bed = cam.tilt.t();
    std::vector<RimLine> lines;
    for (const Frame& frame : frames) {
        std::vector<RimPoint> side[2];
        // (Rims with a shadow beside them are left out: their depth edge is
        // not where the rim is.)
        constexpr int kMaxGapPx = 6;
        for (const RimEdge& e : find_rim_edges(frame, cam, casing_depth_mm, kMaxGapPx)) {
            const double edge_u = 0.5 * (e.u_rim + e.u_floor);
            const double zt = e.z_top / cam.depth_scale;
            const cv::Vec3d p = to_bed * cv::Vec3d((edge_u - cam.cx) / cam.fx * zt, (e.v - cam.cy) / cam.fy * zt, zt);
            side[e.side].push_back({p[1], p[0]});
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
    const double median = median_of(slopes);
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

namespace {

// Where along a row the floor gives way to the rim's top, to a fraction of
// a pixel, in the image: the depth's edge lies up to a fattening width
// outward of the true one, the image's does not. The crossing of the level
// halfway between the floor's and the rim top's, which a symmetric blur
// keeps in place. NaN when the two are too alike to tell apart.
double refine_edge_u(const cv::Mat& bgr, const RimEdge& e) {
    const int step = e.side == 0 ? 1 : -1;
    const cv::Vec3b* row = bgr.ptr<cv::Vec3b>(e.v);
    const auto lum = [&](int u) {
        const cv::Vec3b& p = row[std::clamp(u, 0, bgr.cols - 1)];
        return 0.114 * p[0] + 0.587 * p[1] + 0.299 * p[2];
    };
    // The true edge is 0-3 px inward of the rim's first depth pixel (the
    // depth's fattening): the floor 3-6 px outward of that pixel, and the
    // rim's top from 4 px inward to 3 px short of its inner side, are clear
    // of it and of the blur. A rim top under 8 px wide is too narrow.
    constexpr int kMinRunPx = 8;
    if (e.rim_run < kMinRunPx)
        return std::numeric_limits<double>::quiet_NaN();
    std::vector<double> floor_lum, rim_lum;
    for (int k = 3; k <= 6; ++k)
        floor_lum.push_back(lum(e.u_rim - step * k));
    for (int k = 4; k <= e.rim_run - 3; ++k)
        rim_lum.push_back(lum(e.u_rim + step * k));
    const double lo = detail::median_of(floor_lum), hi = detail::median_of(rim_lum);
    constexpr double kMinContrastDn = 20.0;
    if (std::abs(hi - lo) < kMinContrastDn)
        return std::numeric_limits<double>::quiet_NaN();
    const double level = 0.5 * (lo + hi), sign = hi > lo ? 1.0 : -1.0;
    for (int u = e.u_rim - step * 3; u != e.u_rim + step * 4; u += step) {
        const double a = sign * (lum(u) - level), b = sign * (lum(u + step) - level);
        if (a < 0.0 && b >= 0.0)
            return u + step * (-a / (b - a));
    }
    return std::numeric_limits<double>::quiet_NaN();
}

} // namespace

BinWidthFit measure_bin_width(std::span<const Frame> frames, const PinholeCamera& cam, double casing_depth_mm) {
    BinWidthFit out;
    const cv::Matx33d to_bed = cam.tilt.t();
    const auto bed_x = [&](double u, int v, double z_reported) {
        const double z = z_reported / cam.depth_scale;
        return (to_bed * cv::Vec3d((u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z))[0];
    };
    // A frame's width is the median over its rows with both edges (a cap
    // leaning on a rim, a corner): robust to the rows that are not.
    constexpr size_t kMinRows = 20;
    std::vector<double> frame_widths;
    // Each side's edge phases (where in its pixel the edge truly falls, on
    // a line fitted through the frame's rows). An edge at one phase in
    // every row and frame (a rim square to the rows, a camera that neither
    // yaws nor pitches) is placed no better than the pixel lets it where
    // the image is point-sampled (edges cross halfway between two pixels,
    // wherever they truly lie): up to half a pixel. A sensor's pixels, and
    // the simulator's since it samples edge pixels over their area, place
    // it to a fraction, and the scatter of the rows says so.
    double phase_cos[2] = {0, 0}, phase_sin[2] = {0, 0}, mm_per_px_sum = 0;
    int phased = 0;
    constexpr double kTwoPi = 6.283185307179586;
    for (const Frame& frame : frames) {
        // The image sees the floor in the second camera's shadow.
        constexpr int kMaxShadowPx = 40;
        const std::vector<RimEdge> edges = find_rim_edges(frame, cam, casing_depth_mm, kMaxShadowPx);
        std::vector<double> widths;
        std::vector<cv::Point2f> side_uv[2];
        for (size_t i = 0; i + 1 < edges.size(); ++i) {
            const RimEdge &a = edges[i], &b = edges[i + 1];
            if (a.v != b.v || a.side != 0 || b.side != 1)
                continue;
            const double ua = refine_edge_u(frame.rgb, a), ub = refine_edge_u(frame.rgb, b);
            if (std::isnan(ua) || std::isnan(ub))
                continue;
            widths.push_back(std::abs(bed_x(ub, b.v, b.z_top) - bed_x(ua, a.v, a.z_top)));
            side_uv[0].emplace_back(static_cast<float>(ua), static_cast<float>(a.v));
            side_uv[1].emplace_back(static_cast<float>(ub), static_cast<float>(b.v));
            mm_per_px_sum += 0.5 * (a.z_top + b.z_top) / cam.depth_scale / cam.fx;
        }
        out.rows += static_cast<int>(widths.size());
        if (widths.size() < kMinRows)
            continue;
        frame_widths.push_back(median_of(widths));
        for (int k = 0; k < 2; ++k) {
            cv::Vec4f line; // (dx, dy, x0, y0), least squares
            cv::fitLine(side_uv[k], line, cv::DIST_L2, 0, 0.01, 0.01);
            for (const cv::Point2f& p : side_uv[k]) {
                const double u = line[2] + (p.y - line[3]) * line[0] / line[1];
                phase_cos[k] += std::cos(kTwoPi * u);
                phase_sin[k] += std::sin(kTwoPi * u);
            }
        }
        phased += static_cast<int>(widths.size());
    }
    constexpr size_t kMinFrames = 3;
    if (frame_widths.size() < kMinFrames) {
        out.note = "both side rims in view in too few frames to measure the bins' width (" +
                   std::to_string(frame_widths.size()) + ")";
        return out;
    }
    out.frames_used = static_cast<int>(frame_widths.size());
    out.width_mm = median_of(frame_widths);
    std::vector<double> dev;
    for (const double w : frame_widths)
        dev.push_back(std::abs(w - out.width_mm));
    // The median's standard error from the frames' robust scatter, with a
    // floor: the frames share the rig's errors, so they are not independent.
    constexpr double kMinSdShare = 2e-4;
    const double scatter_mm = std::max(
        1.4826 * median_of(dev) * 1.25 / std::sqrt(static_cast<double>(frame_widths.size())), kMinSdShare * out.width_mm);
    // A pixel's worth of uniform error has sd 1/sqrt(12) px; the phases'
    // mean resultant length (1: one phase, 0: spread evenly) scales it.
    double quantum_px_sq = 0.0;
    for (int k = 0; k < 2; ++k) {
        const double rho = std::hypot(phase_cos[k], phase_sin[k]) / phased;
        quantum_px_sq += rho * rho / 12.0;
    }
    const double quantum_mm = std::sqrt(quantum_px_sq) * mm_per_px_sum / out.rows;
    out.sd_mm = std::hypot(scatter_mm, quantum_mm);
    out.ok = true;
    return out;
}

} // namespace capwatch::pipeline
