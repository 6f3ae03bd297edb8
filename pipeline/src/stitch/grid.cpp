// The orthographic grid: which frame pixels to trust, splatting them into
// bed cells, and filling what the frames did not see.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

namespace capwatch::pipeline {
using namespace detail;

namespace detail {

cv::Rect frame_window(const PinholeCamera& cam, cv::Point2d cam_pos, double x0, double x1, double y0,
                      double y1, double h_min, double h_max) {
    // A pinhole maps the box's edges to lines: its image lies within the
    // corners' (for a tilted rig too).
    double u_lo = 1e9, u_hi = -1e9, v_lo = 1e9, v_hi = -1e9;
    for (double h : {h_min, h_max})
        for (double x : {x0, x1})
            for (double y : {y0, y1}) {
                double u, v, z;
                if (!cam.project(x - cam_pos.x, y - cam_pos.y, h, u, v, z))
                    continue;
                u_lo = std::min(u_lo, u);
                u_hi = std::max(u_hi, u);
                v_lo = std::min(v_lo, v);
                v_hi = std::max(v_hi, v);
            }
    const int c0 = std::clamp(static_cast<int>(std::floor(u_lo)) - 1, 0, cam.width);
    const int c1 = std::clamp(static_cast<int>(std::ceil(u_hi)) + 2, 0, cam.width);
    const int r0 = std::clamp(static_cast<int>(std::floor(v_lo)) - 1, 0, cam.height);
    const int r1 = std::clamp(static_cast<int>(std::ceil(v_hi)) + 2, 0, cam.height);
    return {c0, r0, std::max(0, c1 - c0), std::max(0, r1 - r0)};
}

HeightSpan frame_heights(const Frame& frame, const cv::Rect& band, const PinholeCamera& cam, const StitchConfig& cfg) {
    const double unit = cam.depth_unit_mm;
    const double raw = cam.depth_scale / unit; // true mm to depth values
    const auto d_min = static_cast<uint16_t>(std::clamp(std::ceil((cam.height_mm - cfg.max_height_mm) * raw), 1.0, 65535.0));
    const auto d_max = static_cast<uint16_t>(std::clamp(std::floor((cam.height_mm - cfg.min_height_mm) * raw), 1.0, 65535.0));
    // In int lanes, with selects rather than branches: GCC vectorises this
    // form for x86-64's baseline SSE2 (which has no unsigned 16-bit min or
    // compare) as well as for NEON; the uint16_t form stayed scalar (10 ms a scan).
    const int lo = d_min, hi = d_max;
    int nearest = 65535, farthest = 0;
    for (int v = band.y; v < band.y + band.height; ++v) {
        const uint16_t* row = frame.depth.ptr<uint16_t>(v);
        for (int u = band.x; u < band.x + band.width; ++u) {
            const int d = row[u];
            const int ok = (d >= lo) & (d <= hi);
            const int as_near = ok ? d : 65535, as_far = ok ? d : 0;
            nearest = as_near < nearest ? as_near : nearest;
            farthest = as_far > farthest ? as_far : farthest;
        }
    }
    if (farthest == 0)
        return {cfg.min_height_mm, cfg.max_height_mm};
    if (cam.as_reported())
        return {cam.height_mm - farthest * unit, cam.height_mm - nearest * unit};
    // A tilted rig: a depth is a height that depends on the pixel (the
    // ray's nadir share is linear in u and v: extremes at the corners).
    double nadir_lo = 1e9, nadir_hi = -1e9;
    for (int u : {band.x, band.x + band.width})
        for (int v : {band.y, band.y + band.height}) {
            const cv::Vec3d ray = cam.tilt.t() * cv::Vec3d((u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0);
            nadir_lo = std::min(nadir_lo, ray[2]);
            nadir_hi = std::max(nadir_hi, ray[2]);
        }
    const double s = unit / cam.depth_scale;
    return {std::max(cfg.min_height_mm, cam.height_mm - farthest * s * nadir_hi),
            std::min(cfg.max_height_mm, cam.height_mm - nearest * s * nadir_lo)};
}

GridValues grid_values(const OrthoGrid& grid, const cv::Rect& rect, double max_height_mm) {
    GridValues out{cv::Mat1f(rect.height, rect.width, 0.0f), cv::Mat1b(rect.height, rect.width, uint8_t{0})};
    for (int r = 0; r < rect.height; ++r) {
        const float* vs = grid.value_sum.ptr<float>(rect.y + r) + rect.x;
        const float* cn = grid.count.ptr<float>(rect.y + r) + rect.x;
        float* value = out.value.ptr<float>(r);
        uint8_t* valid = out.valid.ptr<uint8_t>(r);
        for (int c = 0; c < rect.width; ++c)
            if (cn[c] > 0) {
                value[c] = vs[c] / cn[c];
                valid[c] = 1;
            }
    }
    if (max_height_mm > 0) {
        const cv::Mat1f height = grid.height(rect);
        // Highest and lowest height within 2 cells; no sample counts as neither.
        cv::Mat1f hi = height.clone(), lo = height.clone();
        hi.setTo(-1e9f, hi != hi);
        lo.setTo(1e9f, lo != lo);
        const cv::Mat kernel = cv::getStructuringElement(cv::MORPH_RECT, cv::Size(5, 5));
        cv::dilate(hi, hi, kernel);
        cv::erode(lo, lo, kernel);
        const auto limit = static_cast<float>(max_height_mm);
        out.valid.setTo(0, (hi - lo) > limit);
        out.valid.setTo(0, cv::abs(height) > limit);
    }
    return out;
}

} // namespace detail

namespace {

// Visits every trusted depth sample of `window` in one frame: visit(dx, dy,
// h, gray) with the bed offset (dx, dy) of the surface point from
// the optical centre and its height h, in mm. Untrusted samples are: no
// depth, depth outside the plausible heights, foreground fattening, and
// walls (see below).
template <class Visit>
void for_each_trusted_sample(const Frame& frame, const cv::Mat1b* gray, bool edge_guard, const cv::Rect& window,
                             const PinholeCamera& cam, const StitchConfig& cfg, Visit&& visit) {
    const double unit = cam.depth_unit_mm;
    const double inv_fx = 1.0 / cam.fx, inv_fy = 1.0 / cam.fy;
    const double min_z = cam.height_mm - cfg.max_height_mm;
    const double max_z = cam.height_mm - cfg.min_height_mm;
    const int guard = gray && edge_guard ? cfg.edge_guard_px : 0;
    const int step = static_cast<int>(std::lround(cfg.edge_step_mm / unit));

    // Nearest-farther-pixel prefilter for the edge guard: only pixels with a
    // much farther neighbour within the guard need the colour test.
    cv::Mat far_max;
    cv::Rect far_rect;
    if (guard > 0 && window.area() > 0) {
        far_rect = cv::Rect(window.x - guard - 8, window.y - guard - 8, window.width + 2 * guard + 16,
                            window.height + 2 * guard + 16) &
                   cv::Rect(0, 0, cam.width, cam.height);
        const int k = 2 * guard + 1;
        cv::dilate(frame.depth(far_rect), far_max, cv::getStructuringElement(cv::MORPH_RECT, cv::Size(k, k)));
    }
    // Per-column and per-row back-projection factors: bed offset from the
    // optical centre = factor * depth value.
    const float unit_f = static_cast<float>(unit);
    thread_local std::vector<float> col_k;
    col_k.resize(static_cast<size_t>(cam.width));
    for (int u = 0; u < cam.width; ++u)
        col_k[static_cast<size_t>(u)] = static_cast<float>((u - cam.cx) * inv_fx * unit);
    const float wall_x = static_cast<float>(cfg.wall_footprint * unit * inv_fx);
    const float wall_y = static_cast<float>(cfg.wall_footprint * unit * inv_fy);
    // A tilted rig or a depth scale (the rig solve's): the bed offset and
    // nadir depth of a sample are d * (col_ray[u] + row_ray), R^T (x, y, 1).
    const bool straight = cam.as_reported();
    thread_local std::vector<cv::Vec3f> col_ray;
    const double ray_unit = unit / cam.depth_scale;
    if (!straight) {
        col_ray.resize(static_cast<size_t>(cam.width));
        for (int u = 0; u < cam.width; ++u) {
            const double xn = (u - cam.cx) * inv_fx * ray_unit;
            col_ray[static_cast<size_t>(u)] = cv::Vec3f(static_cast<float>(xn * cam.tilt(0, 0)),
                                                        static_cast<float>(xn * cam.tilt(0, 1)),
                                                        static_cast<float>(xn * cam.tilt(0, 2)));
        }
    }
    const double raw = cam.depth_scale / unit; // true mm to depth values
    const uint16_t d_min = static_cast<uint16_t>(std::clamp(std::ceil(min_z * raw), 1.0, 65535.0));
    const uint16_t d_max = static_cast<uint16_t>(std::clamp(std::floor(max_z * raw), 1.0, 65535.0));
    const float height_mm = static_cast<float>(cam.height_mm);
    // Edge rows and columns lack a neighbour for the wall test; they are
    // never inside the bed's view anyway (no stereo match at the border).
    const int u0 = std::max(window.x, 1), u1 = std::min(window.x + window.width, cam.width - 1);
    const int v0 = std::max(window.y, 1), v1 = std::min(window.y + window.height, cam.height - 1);
    // Two passes a row: the depth-range and wall tests, branch-free so they
    // vectorise, into `keep`; then the few edge-guard tests and the visits.
    thread_local std::vector<uint8_t> keep;
    keep.resize(static_cast<size_t>(cam.width));
    const float* ck = col_k.data();
    uint8_t* kp = keep.data();
    for (int v = v0; v < v1; ++v) {
        const uint16_t* drow = frame.depth.ptr<uint16_t>(v);
        const uint16_t* frow = far_max.empty() ? nullptr : far_max.ptr<uint16_t>(v - far_rect.y) - far_rect.x;
        const uint16_t* dup = frame.depth.ptr<uint16_t>(v - 1);
        const uint16_t* ddn = frame.depth.ptr<uint16_t>(v + 1);
        const uint8_t* grow = gray ? gray->ptr<uint8_t>(v) : nullptr;
        const float row_k = static_cast<float>((v - cam.cy) * inv_fy * unit);
        const float row_k_up = static_cast<float>((v - 1 - cam.cy) * inv_fy * unit);
        const float row_k_dn = static_cast<float>((v + 1 - cam.cy) * inv_fy * unit);
        cv::Vec3f row_ray;
        if (!straight) {
            const double yn = (v - cam.cy) * inv_fy;
            for (int j = 0; j < 3; ++j)
                row_ray[j] = static_cast<float>(ray_unit * (yn * cam.tilt(1, j) + cam.tilt(2, j)));
        }
        for (int u = u0; u < u1; ++u) {
            const uint16_t d = drow[u];
            const float df = static_cast<float>(d);
            // No depth (0), or a depth error.
            const bool in_range = (d >= d_min) & (d <= d_max);
            // A wall (a cap's side seen obliquely) back-projects many pixels
            // onto a thin line: its bed footprint along the ray's tilt
            // collapses. Such samples are not the top surface; drop them.
            const uint16_t left = drow[u - 1], right = drow[u + 1], up = dup[u], down = ddn[u];
            const bool wall_x_side = (left != 0) & (right != 0) &
                                     ((ck[u + 1] * right - ck[u - 1] * left) * 0.5f < wall_x * df);
            const bool wall_y_side = (up != 0) & (down != 0) & ((row_k_dn * down - row_k_up * up) * 0.5f < wall_y * df);
            kp[u] = static_cast<uint8_t>(in_range & !wall_x_side & !wall_y_side);
        }
        for (int u = u0; u < u1; ++u) {
            if (!kp[u])
                continue;
            const uint16_t d = drow[u];
            // Foreground fattening: block matching carries a nearer
            // surface's depth a few pixels onto the farther one beside it.
            // A pixel on the near side of a depth step that looks like the
            // far side (colour) rather than like the near surface's inside
            // is such a pixel; its depth is not its own.
            if (frow && frow[u] > d + step && is_fattened_depth(frame.depth, *gray, u, v, guard, step))
                continue;
            const float df = static_cast<float>(d);
            const uint8_t g = grow ? grow[u] : uint8_t{0};
            if (straight) {
                visit(ck[u] * df, row_k * df, height_mm - df * unit_f, g);
            } else {
                const cv::Vec3f ray = col_ray[static_cast<size_t>(u)] + row_ray;
                visit(ray[0] * df, ray[1] * df, height_mm - ray[2] * df, g);
            }
        }
    }
}

} // namespace

namespace detail {

void splat(const Frame& frame, const cv::Rect& window, const SplatParams& p, OrthoGrid& grid) {
    const PinholeCamera& cam = *p.cam;
    const int w = grid.raster.width, h = grid.raster.height;
    // Row-wise bed y of each grid row, for the nadir distance.
    std::vector<float> row_y(static_cast<size_t>(h));
    for (int r = 0; r < h; ++r)
        row_y[static_cast<size_t>(r)] = static_cast<float>(grid.raster.y_of(r));
    const float gx0 = static_cast<float>(grid.raster.x0_mm - p.cam_pos.x);
    const float gy0 = static_cast<float>(grid.raster.y0_mm - p.cam_pos.y);
    const float isx = static_cast<float>(1.0 / grid.raster.mm_per_px_x);
    const float isy = static_cast<float>(1.0 / grid.raster.mm_per_px_y);
    // The grid's planes are whole (never views): one index serves all four.
    CV_Assert(grid.height.isContinuous() && grid.value_sum.isContinuous() && grid.count.isContinuous() &&
              grid.owner.isContinuous());
    float* heights = grid.height.ptr<float>();
    float* value_sums = grid.value_sum.ptr<float>();
    float* counts = grid.count.ptr<float>();
    uint8_t* owners = grid.owner.ptr<uint8_t>();
    for_each_trusted_sample(frame, p.gray, p.edge_guard, window, cam, *p.cfg,
                            [&](float dx, float dy, float sample_h, uint8_t gray_value) {
            const float gcf = (dx - gx0) * isx;
            const float grf = (dy - gy0) * isy;
            if (!(gcf >= 0.0f && grf >= 0.0f && gcf < static_cast<float>(w) && grf < static_cast<float>(h)))
                return;
            const float value = gray_value;
            if (p.tent) {
                // Bilinear weights about the cell centres: each sample's
                // weight is centred on where it landed (see SplatParams::tent).
                const float tc = gcf - 0.5f, tr = grf - 0.5f;
                const int c0 = static_cast<int>(std::floor(tc)), r0 = static_cast<int>(std::floor(tr));
                const float ac = tc - static_cast<float>(c0), ar = tr - static_cast<float>(r0);
                for (int k = 0; k < 4; ++k) {
                    const int c = c0 + (k & 1), r = r0 + (k >> 1);
                    const float weight = ((k & 1) ? ac : 1.0f - ac) * ((k >> 1) ? ar : 1.0f - ar);
                    if (c < 0 || r < 0 || c >= w || r >= h || weight <= 0.0f)
                        continue;
                    const size_t at = static_cast<size_t>(r) * static_cast<size_t>(w) + static_cast<size_t>(c);
                    float& cell_h = heights[at];
                    if (std::isnan(cell_h) || sample_h > cell_h + kSameSurfaceMm) {
                        cell_h = sample_h;
                        value_sums[at] = weight * value;
                        counts[at] = weight;
                    } else if (sample_h > cell_h - kSameSurfaceMm) {
                        float& n = counts[at];
                        cell_h = (cell_h * n + weight * sample_h) / (n + weight);
                        value_sums[at] += weight * value;
                        n += weight;
                    }
                }
                return;
            }
            const int gc = static_cast<int>(gcf), gr = static_cast<int>(grf);
            const size_t at = static_cast<size_t>(gr) * static_cast<size_t>(w) + static_cast<size_t>(gc);

            float& cell_h = heights[at];
            uint8_t& owner = owners[at];
            // Every sample is a real surface point, so the samples of one
            // surface from all frames average (their depth noise is
            // independent); a higher surface occludes a lower one. The owner
            // is the nadir-nearest frame that saw the surface: colour comes
            // from it.
            if (std::isnan(cell_h) || sample_h > cell_h + kSameSurfaceMm) {
                cell_h = sample_h;
                value_sums[at] = value;
                counts[at] = 1.0f;
                owner = p.frame_index;
            } else if (sample_h > cell_h - kSameSurfaceMm) {
                float& n = counts[at];
                cell_h = (cell_h * n + sample_h) / (n + 1.0f);
                value_sums[at] += value;
                n += 1.0f;
                bool nearer = owner == 255;
                if (p.all_cams && !nearer && owner != p.frame_index) {
                    const float row = row_y[static_cast<size_t>(gr)];
                    nearer = std::abs(row - p.cam_pos.y) < std::abs(row - (*p.all_cams)[owner].y);
                }
                if (nearer)
                    owner = p.frame_index;
            }
        });
}

void fill_sampling_gaps(OrthoGrid& grid) {
    const int w = grid.raster.width, h = grid.raster.height;
    struct Fill {
        int r, c;
        float height, value;
        uint8_t owner;
    };
    std::vector<Fill> fills;
    for (int r = 1; r + 1 < h; ++r) {
        const float* up = grid.height.ptr<float>(r - 1);
        const float* mid = grid.height.ptr<float>(r);
        const float* dn = grid.height.ptr<float>(r + 1);
        for (int c = 1; c + 1 < w; ++c) {
            if (!std::isnan(mid[c]))
                continue;
            const int known = !std::isnan(up[c - 1]) + !std::isnan(up[c]) + !std::isnan(up[c + 1]) +
                              !std::isnan(mid[c - 1]) + !std::isnan(mid[c + 1]) + !std::isnan(dn[c - 1]) +
                              !std::isnan(dn[c]) + !std::isnan(dn[c + 1]);
            if (known < 5)
                continue;
            float hs = 0, vs = 0;
            uint8_t owner = 255;
            for (int dr = -1; dr <= 1; ++dr)
                for (int dc = -1; dc <= 1; ++dc) {
                    const float nh = grid.height(r + dr, c + dc);
                    if ((dr || dc) && !std::isnan(nh)) {
                        hs += nh;
                        vs += grid.value_sum(r + dr, c + dc) / grid.count(r + dr, c + dc);
                        owner = grid.owner(r + dr, c + dc);
                    }
                }
            fills.push_back({r, c, hs / static_cast<float>(known), vs / static_cast<float>(known), owner});
        }
    }
    for (const Fill& f : fills) {
        grid.height(f.r, f.c) = f.height;
        grid.value_sum(f.r, f.c) = f.value;
        grid.count(f.r, f.c) = 1.0f;
        grid.owner(f.r, f.c) = f.owner;
    }
}

} // namespace detail

namespace {

// Sorts by `value` (finite floats), stable: an LSD radix sort on the
// order-preserving bit pattern, three 11-bit digits. The seeds of a fill are
// ~80,000 a mosaic; std::sort took 3.8 ms of them, this ~0.5 ms. (The
// standard library has no radix sort; this is the textbook one.)
template <class T>
void sort_by_value(std::vector<T>& items) {
    const size_t n = items.size();
    std::vector<uint32_t> key(n);
    for (size_t i = 0; i < n; ++i) {
        uint32_t bits;
        std::memcpy(&bits, &items[i].value, sizeof bits);
        key[i] = (bits & 0x80000000u) ? ~bits : bits | 0x80000000u; // negatives reversed, below positives
    }
    std::vector<T> items_tmp(n);
    std::vector<uint32_t> key_tmp(n);
    for (int shift = 0; shift < 32; shift += 11) {
        std::array<size_t, 2049> start{};
        for (size_t i = 0; i < n; ++i)
            ++start[((key[i] >> shift) & 0x7ffu) + 1];
        for (size_t d = 1; d < start.size(); ++d)
            start[d] += start[d - 1];
        for (size_t i = 0; i < n; ++i) {
            const size_t at = start[(key[i] >> shift) & 0x7ffu]++;
            items_tmp[at] = items[i];
            key_tmp[at] = key[i];
        }
        items.swap(items_tmp);
        key.swap(key_tmp);
    }
}

} // namespace

namespace detail {

cv::Mat1b fill_holes(cv::Mat1f& height, int reach, cv::Mat1i& source) {
    const int w = height.cols, h = height.rows;
    cv::Mat1b filled(height.size(), uint8_t{0});
    source.create(height.size());
    source.setTo(-1);
    if (reach <= 0)
        return filled;
    CV_Assert(height.isContinuous());
    // The flood works on a copy padded by one cell, so that neighbours need
    // no bounds test: `open` marks the unknown cells not yet filled, `known`
    // the measured ones (the padding is neither).
    const int pw = w + 2;
    const auto padded = [pw](int r, int c) { return (r + 1) * pw + c + 1; };
    std::vector<uint8_t> open(static_cast<size_t>((h + 2) * pw), 0), known(open.size(), 0);
    for (int r = 0; r < h; ++r) {
        const float* row = height.ptr<float>(r);
        uint8_t* o = &open[static_cast<size_t>(padded(r, 0))];
        uint8_t* k = &known[static_cast<size_t>(padded(r, 0))];
        for (int c = 0; c < w; ++c) {
            o[c] = std::isnan(row[c]) ? 1 : 0;
            k[c] = static_cast<uint8_t>(1 - o[c]);
        }
    }
    const std::array<int, 8> neighbours{-pw - 1, -pw, -pw + 1, -1, 1, pw - 1, pw, pw + 1}; // row-major order
    const auto unpadded = [pw, w](int p) { return (p / pw - 1) * w + (p % pw - 1); };
    struct Seed {
        float value;
        int index; // padded
    };
    // Seeds: the known neighbours of unknown cells (holes are few), each once.
    std::vector<Seed> seeds;
    std::vector<uint8_t> seeded(open.size(), 0);
    float* heights = height.ptr<float>();
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            const int p = padded(r, c);
            if (!open[static_cast<size_t>(p)])
                continue;
            for (const int d : neighbours) {
                const auto q = static_cast<size_t>(p + d);
                if (!known[q] || seeded[q])
                    continue;
                seeded[q] = 1;
                seeds.push_back({heights[unpadded(p + d)], p + d});
            }
        }
    // A filled cell takes its seed's value unchanged, so processing the seeds
    // from the lowest up, each flooding breadth-first within reach, is the
    // priority flood without a heap: every cell is filled once.
    sort_by_value(seeds);
    std::vector<int> frontier, next;
    for (const Seed& seed : seeds) {
        const int seed_index = unpadded(seed.index);
        frontier.assign(1, seed.index);
        for (int dist = 0; dist < reach && !frontier.empty(); ++dist) {
            next.clear();
            for (const int p : frontier)
                for (const int d : neighbours) {
                    const int q = p + d;
                    if (!open[static_cast<size_t>(q)])
                        continue;
                    open[static_cast<size_t>(q)] = 0;
                    const int i = unpadded(q);
                    heights[i] = seed.value;
                    filled.ptr<uint8_t>()[i] = 255;
                    source.ptr<int>()[i] = seed_index;
                    next.push_back(q);
                }
            frontier.swap(next);
        }
    }
    return filled;
}

} // namespace detail

// Where a pixel's gray lies between the far side's (0) and the near side's
// (1) below which its depth is taken for fattening.
// Measured on the simulator: 0.5 drops many of a cap's own blurred edge
// pixels (caps shrink and shift by ~1 mm); 0.3 keeps them and still takes
// the fattened ones out; lower lets fattening back onto the casing.
constexpr float kFattenedColourShare = 0.3f;

bool is_fattened_depth(const cv::Mat& depth, const cv::Mat1b& gray, int u, int v, int guard, int step) {
    const uint16_t d = depth.at<uint16_t>(v, u);
    static constexpr int dirs[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
    for (const auto& dir : dirs) {
        // Holes do not count toward the guard: the occlusion strip beside a
        // cap often lies between the fattened pixels and the far surface.
        for (int k = 1, seen = 0; seen < guard && k <= guard + 8; ++k) {
            const int qu = u + dir[0] * k, qv = v + dir[1] * k;
            if (qu < 0 || qv < 0 || qu >= depth.cols || qv >= depth.rows)
                break;
            const uint16_t dq = depth.at<uint16_t>(qv, qu);
            if (!dq)
                continue;
            ++seen;
            if (dq <= d + step)
                continue;
            const int fu = u - dir[0] * (guard + 1), fv = v - dir[1] * (guard + 1);
            if (fu < 0 || fv < 0 || fu >= depth.cols || fv >= depth.rows)
                return false;
            const uint16_t df = depth.at<uint16_t>(fv, fu);
            if (!df || std::abs(int(df) - int(d)) > step)
                return false; // no clean inside to compare with
            // Fattened only if clearly the far side's colour: blur makes the
            // near surface's own edge pixels a mix of both.
            const float far = gray(qv, qu), near = gray(fv, fu);
            const float contrast = near - far;
            if (std::abs(contrast) < 8.0f)
                return false; // no colour edge to tell them apart
            return (gray(v, u) - far) / contrast < kFattenedColourShare;
        }
    }
    return false;
}

} // namespace capwatch::pipeline
