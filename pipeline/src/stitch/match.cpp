// Pair matching between neighbouring frames and the rail solve that turns
// the matched steps into camera positions.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <stdexcept>

namespace capwatch::pipeline {
using namespace detail;

namespace {

// The cells of a matching grid that are casing: no higher or lower than
// cfg.match_max_height_mm, and not within 2 cells of a step that high (a
// cap's or a rim's edge).
GridValues match_cells(const OrthoGrid& grid, const cv::Rect& rect, const StitchConfig& cfg) {
    return grid_values(grid, rect, cfg.match_max_height_mm);
}

// Matches `strip` rows of frame `src` in frame `dst` in the orthographic
// domain and returns the measured c[dst] - c[src] in bed mm. `rows_in_bed`
// gets how many template rows lie inside the bed region.
PairMatch match_strip_ortho(const Frame& src, const cv::Mat1b& gray_src, HeightSpan h_src, cv::Point2d cam_src,
                            int strip_top, int strip_rows, const Frame& dst, const cv::Mat1b& gray_dst,
                            HeightSpan h_dst, cv::Point2d cam_dst_reported, const PinholeCamera& cam,
                            const BedRegion& region, const StitchConfig& cfg, int& rows_in_bed) {
    // One grid cell ~ `match_cell_px` frame pixels at the casing: cells
    // average the pixels that land in them (a low-pass; splatting only
    // every n-th pixel instead aliases the texture: measured, it costs
    // accuracy and saves little).
    const int cell = std::max(1, cfg.match_cell_px);
    const double s = cam.mm_per_px_y() * cell;
    // Where the strip's pixels land depends on what they see (casing, caps,
    // a rim, the floor behind a bin): splat them into a grid that covers any
    // plausible height, inside the bed region, and keep the rows they fill.
    const double tx0 = std::max(region.x_min_mm, cam_src.x - cfg.match_half_width_mm) + cfg.search_x_mm;
    const double tx1 = std::min(region.x_max_mm, cam_src.x + cfg.match_half_width_mm) - cfg.search_x_mm;
    auto bed_y = [&](double v, double h) { return cam_src.y + (v - cam.cy) * (cam.height_mm - h) / cam.fy; };
    // (A tilted rig's rows land up to this much farther along.)
    const double tilt_mm = (cam.height_mm - cfg.min_height_mm) * std::hypot(cam.tilt(0, 2), cam.tilt(1, 2)) * 1.2;
    const int strip_end = strip_top + strip_rows;
    const double y_lo = std::max(region.y_min_mm, std::min({bed_y(strip_top, cfg.max_height_mm),
                                                            bed_y(strip_top, cfg.min_height_mm)}) - tilt_mm);
    const double y_hi = std::min(region.y_max_mm, std::max({bed_y(strip_end, cfg.max_height_mm),
                                                            bed_y(strip_end, cfg.min_height_mm)}) + tilt_mm);
    // The destination is splatted as if it stood a whole number of cells
    // from the source, so that both frames' pixel lattices fall alike on
    // the grid and are resampled alike. Otherwise the bilinear weights
    // smooth the two differently, skewed by where each lattice falls, and
    // the step depended on the grid's origin: on tuning seeds 101-103 the
    // steps read 0.01 % short as reported and 0.08 % short once a 0.01 deg
    // tilt moved the origin by a fifth of a cell; aligned, 0.04-0.06 %
    // short either way. What is left is the peak fit's pull toward whole
    // cells (a drift of 0.17 cells a step reads 8 % short).
    const cv::Point2d reported_step = cam_dst_reported - cam_src;
    const cv::Point2d cam_dst = cam_src + cv::Point2d(std::round(reported_step.x / s) * s,
                                                      std::round(reported_step.y / s) * s);
    PairMatch out;
    out.step_mm = cam_dst - cam_src;
    rows_in_bed = 0;
    if (y_hi - y_lo < 8 * cam.mm_per_px_y()) {
        out.match.reason = "the strip sees too little of the bed region";
        return out;
    }
    Raster wide;
    wide.x0_mm = tx0;
    wide.y0_mm = y_lo;
    wide.mm_per_px_x = wide.mm_per_px_y = s;
    wide.width = std::max(1, static_cast<int>((tx1 - tx0) / s));
    wide.height = std::max(1, static_cast<int>((y_hi - y_lo) / s));
    OrthoGrid ga(wide);
    // (The grid allows for any plausible height; the pixel window only for
    // the heights this frame sees: pixels outside it land outside the grid.)
    cv::Rect win = frame_window(cam, cam_src, tx0, tx1, y_lo, y_hi, h_src.lo_mm, h_src.hi_mm);
    const int r0 = std::max(win.y, strip_top), r1 = std::min(win.y + win.height, strip_end);
    if (r1 <= r0 || win.width <= 0) {
        out.match.reason = "the strip sees too little of the bed region";
        return out;
    }
    win.y = r0;
    win.height = r1 - r0;
    // The edge guard drops fattened depth: casing pixels beside a cap given
    // the cap's depth land toward each frame's nadir, differently in the two
    // frames (measured without it, when caps were matched too: steps read
    // 0.2 % short). Matching on the casing alone drops most of them anyway;
    // the guard costs ~1 ms a scan.
    splat(src, win, SplatParams{&cam, &cfg, cam_src, 0, nullptr, &gray_src, true, true}, ga);
    // The longest run of rows at least half filled is the template.
    // (Gaps of the pixel pitch are not filled on matching grids.)
    int best_start = 0, best_len = 0;
    const auto filled_cells = [&](int r) {
        const float* cn = ga.count.ptr<float>(r);
        return static_cast<int>(std::count_if(cn, cn + wide.width, [](float x) { return x > 0; }));
    };
    for (int r = 0, start = 0, len = 0; r <= wide.height; ++r) {
        const bool filled = r < wide.height && filled_cells(r) * 2 >= wide.width;
        if (filled) {
            if (len++ == 0)
                start = r;
        } else {
            if (len > best_len) {
                best_len = len;
                best_start = start;
            }
            len = 0;
        }
    }
    rows_in_bed = best_len * cell;
    if (best_len < 8 / cell) {
        out.match.reason = "the strip sees too little of the bed (no depth)";
        return out;
    }
    Raster tr = wide;
    tr.y0_mm = wide.y0_mm + best_start * s;
    tr.height = best_len;
    const GridValues templ = match_cells(ga, cv::Rect(0, best_start, wide.width, best_len), cfg);
    out.casing_share = static_cast<double>(cv::countNonZero(templ.valid)) /
                       (static_cast<double>(wide.width) * static_cast<double>(strip_rows / cell));

    const int mx = static_cast<int>(std::ceil(cfg.search_x_mm / s));
    const int my = static_cast<int>(std::ceil(cfg.search_y_mm / s));
    Raster sr = tr;
    sr.x0_mm = tr.x0_mm - mx * s;
    sr.y0_mm = tr.y0_mm - my * s;
    sr.width = tr.width + 2 * mx;
    sr.height = tr.height + 2 * my;
    OrthoGrid gb(sr);
    splat(dst,
          frame_window(cam, cam_dst, sr.x0_mm, sr.x0_mm + sr.width * s, sr.y0_mm, sr.y0_mm + sr.height * s,
                       h_dst.lo_mm, h_dst.hi_mm),
          SplatParams{&cam, &cfg, cam_dst, 1, nullptr, &gray_dst, true, true}, gb);
    // Only the casing is compared. What stands on it looks different from
    // two stops: a cap's highlight and its sides move with the camera, and
    // the casing it or a rim hides differs. Measured on tuning seeds 101-103
    // with caps, compared on everything the steps read 0.1-0.2 % off (by the
    // seed, the sign changing with what the strip held) and strips crossing
    // a rim 0.6-0.8 mm long; on the casing alone, 0.01 % with 0.03 mm
    // scatter. Holes (sampling gaps, what is hidden) are left out of the
    // score, not filled.
    out.match = match_template_masked(match_cells(gb, cv::Rect(0, 0, sr.width, sr.height), cfg), templ,
                                      cfg.min_score);
    // Template content at grid (0,0) lies at bed (tr.x0, tr.y0) by the source
    // frame's assumed position and at (sr.x0 + shift*s) by the destination's:
    // the difference is how far the real step differs from the assumed one.
    out.step_mm += cv::Point2d(tr.x0_mm - (sr.x0_mm + out.match.shift_px.x * s),
                               tr.y0_mm - (sr.y0_mm + out.match.shift_px.y * s));
    return out;
}

} // namespace

namespace detail {

PairMatch match_pair_ortho(const Frame& a, const cv::Mat1b& gray_a, HeightSpan h_a, const Frame& b,
                           const cv::Mat1b& gray_b, HeightSpan h_b, cv::Point2d cam_a, cv::Point2d cam_b,
                           const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg,
                           PairStrips strips) {
    const int strip = std::clamp(static_cast<int>(std::lround(cfg.match_strip_mm / cam.mm_per_px_y())), 8,
                                 cam.height / 2);
    const double mid_strip_v = 0.5 * strip - cam.cy; // strip centre from the optical axis, px (top strip)
    const double bed_middle = 0.5 * (region.y_min_mm + region.y_max_mm);
    const double bottom_y = cam_a.y - mid_strip_v * cam.height_mm / cam.fy;
    const double top_y = cam_b.y + mid_strip_v * cam.height_mm / cam.fy;
    auto bottom = [&](int& rows) {
        return match_strip_ortho(a, gray_a, h_a, cam_a, cam.height - strip, strip, b, gray_b, h_b, cam_b, cam,
                                 region, cfg, rows);
    };
    auto top = [&](int& rows) {
        PairMatch m =
            match_strip_ortho(b, gray_b, h_b, cam_b, 0, strip, a, gray_a, h_a, cam_a, cam, region, cfg, rows);
        m.step_mm = -m.step_mm;
        return m;
    };
    // First the strip halfway between the two stops: both frames see it from
    // nearly straight above and from mirrored angles, so what parallax does
    // to it (a cap's side, the casing a cap or rim hides, fattened depth)
    // is alike in both and cancels. Strips at the frames' edges see it from
    // 15-25 deg off the axis, differently in each frame (measured on a
    // noiseless bed, before matching on the casing alone: a strip over the
    // gap between bins read the step 0.6-1 mm short).
    std::optional<PairMatch> weak_middle;
    if (strips == PairStrips::MiddleFirst) {
        const double mid_v = cam.cy + 0.5 * (cam_b.y - cam_a.y) * cam.fy / cam.height_mm;
        const int mid_top = std::clamp(static_cast<int>(std::lround(mid_v - 0.5 * strip)), 0, cam.height - strip);
        int rows = 0;
        PairMatch middle = match_strip_ortho(a, gray_a, h_a, cam_a, mid_top, strip, b, gray_b, h_b, cam_b, cam,
                                             region, cfg, rows);
        // Over the gap between two bins the middle strip holds rims and
        // floor, and little casing to compare (6 % of its cells on test
        // seed 301, against 19-45 % elsewhere): its match then rests on a
        // few rows at the strip's ends and read a 61.15 mm step 0.16 mm
        // short. The edge strips see casing past the rims: +0.05 mm. It
        // is kept for when they both fail.
        constexpr double kMinCasingShare = 0.12;
        if (middle.match.ok && rows * 4 >= strip * 3) {
            if (middle.casing_share >= kMinCasingShare)
                return middle;
            weak_middle = middle;
        }
    }
    const bool bottom_first = std::abs(bottom_y - bed_middle) <= std::abs(top_y - bed_middle);
    int rows_first = 0, rows_second = 0;
    PairMatch first = bottom_first ? bottom(rows_first) : top(rows_first);
    if (first.match.ok && rows_first * 4 >= strip * 3)
        return first;
    PairMatch second = bottom_first ? top(rows_second) : bottom(rows_second);
    if (second.match.ok && (!first.match.ok || second.match.score > first.match.score))
        return second;
    if (!first.match.ok && weak_middle)
        return *weak_middle;
    return first;
}

PairMatch match_pair_frames(const cv::Mat1b& gray_a, const cv::Mat1b& gray_b, cv::Point2d cam_a,
                            cv::Point2d cam_b, const PinholeCamera& cam, const StitchConfig& cfg) {
    const double pred_dx = (cam_b.x - cam_a.x) * cam.fx / cam.height_mm;
    const double pred_dy = (cam_b.y - cam_a.y) * cam.fy / cam.height_mm;
    const int sx = static_cast<int>(std::ceil(cfg.search_x_mm * cam.fx / cam.height_mm));
    const int sy = static_cast<int>(std::ceil(cfg.search_y_mm * cam.fy / cam.height_mm));
    const int strip = std::clamp(cfg.strip_px, 8, cam.height / 2);
    const int top = cam.height - strip;
    const cv::Rect trect(sx + 1, top, cam.width - 2 * (sx + 1), strip);
    // Search rows and columns around the predicted position, inside frame b.
    const int pr = static_cast<int>(std::lround(top - pred_dy)) - sy;
    const int pc = static_cast<int>(std::lround(trect.x - pred_dx)) - sx;
    const cv::Rect want(pc, pr, trect.width + 2 * sx, strip + 2 * sy);
    const cv::Rect srect = want & cv::Rect(0, 0, cam.width, cam.height);
    PairMatch out;
    if (srect.width < trect.width || srect.height < trect.height) {
        out.match.reason = "search band leaves the frame";
        out.step_mm = cam_b - cam_a;
        return out;
    }
    out.match = match_template(gray_b(srect), gray_a(trect), cfg.min_score);
    const double found_dx = trect.x - (srect.x + out.match.shift_px.x);
    const double found_dy = trect.y - (srect.y + out.match.shift_px.y);
    out.step_mm = {found_dx * cam.height_mm / cam.fx, found_dy * cam.height_mm / cam.fy};
    return out;
}

} // namespace detail

// The peak of a score surface `result` as a MatchResult: refused under
// `min_score` or on the edge of the search range, else refined to sub-pixel.
MatchResult detail::peak_of(const cv::Mat1f& result, double min_score, bool gaussian) {
    MatchResult out;
    double best;
    cv::Point at;
    cv::minMaxLoc(result, nullptr, &best, nullptr, &at);
    out.score = std::isfinite(best) ? best : 0.0;
    out.shift_px = {double(at.x), double(at.y)};
    if (!(out.score >= min_score)) {
        out.reason = "best score " + std::to_string(out.score).substr(0, 5) + " under " +
                     std::to_string(min_score).substr(0, 5);
        return out;
    }
    const bool inner_x = at.x > 0 && at.x + 1 < result.cols;
    const bool inner_y = at.y > 0 && at.y + 1 < result.rows;
    if ((result.cols > 1 && !inner_x) || (result.rows > 1 && !inner_y)) {
        out.reason = "peak on the edge of the search range";
        return out;
    }
    // Sub-pixel peak: a quadratic through the peak and its neighbours (of
    // the log score with `gaussian`, whose peak is a Gaussian's). In 2-D the
    // cross term counts: the casing's texture makes the peak an ellipse at
    // an angle to the axes, and fitting each axis alone through the best
    // row moves x by the angle times y's fraction (measured on a textured
    // plane: x off by up to 0.09 px as y's fraction went from 0 to 0.5,
    // which reads a carriage's drift 14 % short).
    // (Taken only where all nine scores are positive, with `gaussian`.)
    const auto value = [&](int dy, int dx) {
        const float v = result(at.y + dy, at.x + dx);
        return gaussian ? std::log(v) : v;
    };
    bool refined = false;
    if (inner_x && inner_y) {
        bool positive = true;
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx)
                positive = positive && result(at.y + dy, at.x + dx) > 0;
        if (positive || !gaussian) {
            const double f0 = value(0, 0);
            const double gx = 0.5 * (value(0, 1) - value(0, -1)), gy = 0.5 * (value(1, 0) - value(-1, 0));
            const double hxx = value(0, 1) - 2 * f0 + value(0, -1), hyy = value(1, 0) - 2 * f0 + value(-1, 0);
            const double hxy = 0.25 * (value(1, 1) - value(1, -1) - value(-1, 1) + value(-1, -1));
            const double det = hxx * hyy - hxy * hxy;
            if (hxx < 0 && det > 1e-12) { // a maximum
                const double dx = -(hyy * gx - hxy * gy) / det, dy = -(hxx * gy - hxy * gx) / det;
                if (std::abs(dx) <= 1.0 && std::abs(dy) <= 1.0) {
                    out.shift_px += cv::Point2d(dx, dy);
                    refined = true;
                }
            }
        }
    }
    if (!refined) {
        auto refine = [gaussian](float lo, float mid, float hi) {
            if (gaussian && lo > 0 && mid > 0 && hi > 0) {
                const float a = std::log(lo), b = std::log(mid), c = std::log(hi);
                const float d = a - 2 * b + c;
                return std::abs(d) > 1e-9f ? std::clamp(0.5f * (a - c) / d, -0.5f, 0.5f) : 0.0f;
            }
            const float denom = lo - 2 * mid + hi;
            return std::abs(denom) > 1e-9f ? std::clamp(0.5f * (lo - hi) / denom, -0.5f, 0.5f) : 0.0f;
        };
        if (inner_x)
            out.shift_px.x += refine(result(at.y, at.x - 1), result(at.y, at.x), result(at.y, at.x + 1));
        if (inner_y)
            out.shift_px.y += refine(result(at.y - 1, at.x), result(at.y, at.x), result(at.y + 1, at.x));
    }
    out.ok = true;
    return out;
}

MatchResult match_template(const cv::Mat& search, const cv::Mat& templ, double min_score) {
    MatchResult out;
    if (templ.empty() || search.cols < templ.cols || search.rows < templ.rows) {
        out.reason = "search image smaller than the template";
        return out;
    }
    cv::Scalar mean, stddev;
    cv::meanStdDev(templ, mean, stddev);
    if (stddev[0] < 1.0) {
        out.reason = "template has no texture (dark or blank frame)";
        return out;
    }
    cv::Mat1f result;
    cv::matchTemplate(search, templ, result, cv::TM_CCOEFF_NORMED);
    return peak_of(result, min_score);
}

std::vector<double> solve_positions(std::span<const double> reported, std::span<const double> step,
                                    std::span<const uint8_t> use_step, double rail_sigma_mm,
                                    double match_sigma_mm) {
    const size_t n = reported.size();
    if (n == 0)
        return {};
    // Normal equations of a chain: tridiagonal, solved by the Thomas algorithm.
    const double wr = 1.0 / (rail_sigma_mm * rail_sigma_mm);
    const double wm = 1.0 / (match_sigma_mm * match_sigma_mm);
    std::vector<double> diag(n, wr), off(n, 0.0), rhs(n);
    for (size_t i = 0; i < n; ++i)
        rhs[i] = wr * reported[i];
    for (size_t i = 0; i + 1 < n; ++i) {
        if (!use_step[i])
            continue;
        diag[i] += wm;
        diag[i + 1] += wm;
        off[i] -= wm; // coupling between i and i+1
        rhs[i] -= wm * step[i];
        rhs[i + 1] += wm * step[i];
    }
    std::vector<double> c(n), d(n), x(n);
    c[0] = off[0] / diag[0];
    d[0] = rhs[0] / diag[0];
    for (size_t i = 1; i < n; ++i) {
        const double m = diag[i] - off[i - 1] * c[i - 1];
        c[i] = off[i] / m;
        d[i] = (rhs[i] - off[i - 1] * d[i - 1]) / m;
    }
    x[n - 1] = d[n - 1];
    for (size_t i = n - 1; i-- > 0;)
        x[i] = d[i] - c[i] * x[i + 1];
    return x;
}

} // namespace capwatch::pipeline
