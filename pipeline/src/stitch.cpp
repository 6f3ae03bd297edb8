#include "capwatch/pipeline/stitch.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

namespace capwatch::pipeline {
namespace {

constexpr float kUnknown = std::numeric_limits<float>::quiet_NaN();

void validate_frames(std::span<const Frame> frames, const PinholeCamera& camera) {
    for (size_t i = 0; i < frames.size(); ++i) {
        const Frame& f = frames[i];
        if (f.rgb.type() != CV_8UC3 || f.depth.type() != CV_16UC1)
            throw std::invalid_argument("stitch: frame " + std::to_string(i) +
                                        " must be CV_8UC3 RGB and CV_16UC1 depth");
        if (f.rgb.cols != camera.width || f.rgb.rows != camera.height || f.depth.size() != f.rgb.size())
            throw std::invalid_argument("stitch: frame " + std::to_string(i) + " is " +
                                        std::to_string(f.rgb.cols) + "x" + std::to_string(f.rgb.rows) +
                                        ", camera is " + std::to_string(camera.width) + "x" +
                                        std::to_string(camera.height));
        if (i > 0 && !(f.rail_mm > frames[i - 1].rail_mm))
            throw std::invalid_argument("stitch: frames must be in increasing rail order (frame " +
                                        std::to_string(i) + ")");
    }
}

// A bed-aligned grid that frame pixels are splatted into.
struct OrthoGrid {
    Raster raster;
    cv::Mat1f height;     // max height of the samples kept; NaN = none
    cv::Mat1f value_sum;  // gray value sum of the samples kept (matching grids)
    cv::Mat1f count;      // number of samples averaged into the cell
    cv::Mat1b owner;      // frame index of the kept samples (mosaic grid); 255 = none

    explicit OrthoGrid(const Raster& r)
        : raster(r), height(r.height, r.width, kUnknown), value_sum(r.height, r.width, 0.0f),
          count(r.height, r.width, 0.0f), owner(r.height, r.width, uint8_t{255}) {}
};

// Samples within this many mm of a cell's highest sample are averaged (depth
// noise); a sample higher than that replaces them (it occludes them).
constexpr float kSameSurfaceMm = 4.0f;

// The frame rows and columns whose pixels can land in bed box [x0,x1]x[y0,y1]
// for any surface height in [h_min, h_max].
cv::Rect frame_window(const PinholeCamera& cam, cv::Point2d cam_pos, double x0, double x1, double y0,
                      double y1, double h_min, double h_max) {
    double u_lo = 1e9, u_hi = -1e9, v_lo = 1e9, v_hi = -1e9;
    for (double h : {h_min, h_max}) {
        const double z = cam.height_mm - h;
        for (double x : {x0, x1}) {
            const double u = cam.cx + cam.fx * (x - cam_pos.x) / z;
            u_lo = std::min(u_lo, u);
            u_hi = std::max(u_hi, u);
        }
        for (double y : {y0, y1}) {
            const double v = cam.cy + cam.fy * (y - cam_pos.y) / z;
            v_lo = std::min(v_lo, v);
            v_hi = std::max(v_hi, v);
        }
    }
    const int c0 = std::clamp(static_cast<int>(std::floor(u_lo)) - 1, 0, cam.width);
    const int c1 = std::clamp(static_cast<int>(std::ceil(u_hi)) + 2, 0, cam.width);
    const int r0 = std::clamp(static_cast<int>(std::floor(v_lo)) - 1, 0, cam.height);
    const int r1 = std::clamp(static_cast<int>(std::ceil(v_hi)) + 2, 0, cam.height);
    return {c0, r0, std::max(0, c1 - c0), std::max(0, r1 - r0)};
}

// The heights one frame's trusted depth spans (within the configured
// plausible range), so its pixel windows need not allow for any plausible
// height: at the full range a window is about a quarter larger than the
// caps and casing a frame sees need.
struct HeightSpan {
    double lo_mm, hi_mm;
};

HeightSpan frame_heights(const Frame& frame, const cv::Rect& band, const PinholeCamera& cam, const StitchConfig& cfg) {
    const double unit = cam.depth_unit_mm;
    const auto d_min = static_cast<uint16_t>(std::clamp(std::ceil((cam.height_mm - cfg.max_height_mm) / unit), 1.0, 65535.0));
    const auto d_max = static_cast<uint16_t>(std::clamp(std::floor((cam.height_mm - cfg.min_height_mm) / unit), 1.0, 65535.0));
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
    return {cam.height_mm - farthest * unit, cam.height_mm - nearest * unit};
}

// How one frame is splatted into a grid.
struct SplatParams {
    const PinholeCamera* cam;
    const StitchConfig* cfg;
    cv::Point2d cam_pos;                                // where the frame was taken, bed mm
    uint8_t frame_index = 0;
    const std::vector<cv::Point2d>* all_cams = nullptr; // set: track the nadir-nearest owner of each cell
    const cv::Mat1b* gray = nullptr;                    // the frame's gray image: cell values, edge guard
    bool edge_guard = true;                             // drop fattened depth (see for_each_trusted_sample)
};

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
    const uint16_t d_min = static_cast<uint16_t>(std::clamp(std::ceil(min_z / unit), 1.0, 65535.0));
    const uint16_t d_max = static_cast<uint16_t>(std::clamp(std::floor(max_z / unit), 1.0, 65535.0));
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
            visit(ck[u] * df, row_k * df, height_mm - df * unit_f, grow ? grow[u] : uint8_t{0});
        }
    }
}

// Back-projects the trusted samples of `window` of one frame into `grid`.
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
            const int gc = static_cast<int>(gcf), gr = static_cast<int>(grf);
            const size_t at = static_cast<size_t>(gr) * static_cast<size_t>(w) + static_cast<size_t>(gc);

            float& cell_h = heights[at];
            uint8_t& owner = owners[at];
            const float value = gray_value;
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

// Fills single-cell gaps left by the frame's pixel pitch being coarser than
// the grid: a cell with no sample but at least 5 of 8 neighbours with one
// lies on a surface some frame saw, and takes their mean.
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

// Fills unknown heights from known neighbours, lowest first (a priority
// flood): holes beside caps are the casing the cap hid (occlusion) or
// blurred (edge fattening), so the lower side of a hole fills it. A cell is
// filled only within `reach` cells of a measured one. Farther than that (the
// floor hidden behind a bin, the far side of a tall cap at the bed's edge)
// no frame saw: it stays unknown. (The holes beside touching caps join into
// one web across the bed, so the size of a hole cannot tell a hole from an
// unseen region; the distance can.) Returns the mask of cells filled;
// `source` gets, for each filled cell, the index of the measured cell its
// height came from (-1 elsewhere): the colour of hidden cells.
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

// The mean gray value of the cells of `rect` of a matching grid, 8-bit
// (rounded as convertTo rounds), holes set to the mean of the whole grid
// so they neither add nor remove correlation. One pass: each cell's mean is
// divided out once, for the grid's mean and the image alike.
cv::Mat1b grid_image(const OrthoGrid& grid, const cv::Rect& rect) {
    double sum = 0;
    long n = 0;
    cv::Mat1b img(rect.height, rect.width);
    cv::Mat1b hole_mask(rect.height, rect.width, uint8_t{0});
    for (int r = 0; r < grid.raster.height; ++r) {
        const float* vs = grid.value_sum.ptr<float>(r);
        const float* cn = grid.count.ptr<float>(r);
        const bool in_rows = r >= rect.y && r < rect.y + rect.height;
        uint8_t* out = in_rows ? img.ptr<uint8_t>(r - rect.y) - rect.x : nullptr;
        uint8_t* hole = in_rows ? hole_mask.ptr<uint8_t>(r - rect.y) - rect.x : nullptr;
        for (int c = 0; c < grid.raster.width; ++c) {
            const bool in_rect = in_rows && c >= rect.x && c < rect.x + rect.width;
            if (cn[c] > 0) {
                const float mean = vs[c] / cn[c];
                sum += mean;
                ++n;
                if (in_rect)
                    out[c] = cv::saturate_cast<uint8_t>(mean);
            } else if (in_rect) {
                hole[c] = 255;
            }
        }
    }
    const uint8_t hole = cv::saturate_cast<uint8_t>(n ? static_cast<float>(sum / static_cast<double>(n)) : 0.0f);
    img.setTo(hole, hole_mask);
    return img;
}

// Matches pair (i, i+1) in the orthographic domain: the bed footprint of
// frame i's bottom strip, back-projected with its own depth, is found in the
// back-projection of frame i+1 around the rail-predicted position. Returns
// the measured displacement c[i+1] - c[i] in bed mm.
struct PairMatch {
    cv::Point2d step_mm;
    MatchResult match;
};

// Matches `strip` rows of frame `src` in frame `dst` in the orthographic
// domain and returns the measured c[dst] - c[src] in bed mm. `rows_in_bed`
// gets how many template rows lie inside the bed region.
PairMatch match_strip_ortho(const Frame& src, const cv::Mat1b& gray_src, HeightSpan h_src, cv::Point2d cam_src,
                            int strip_top, int strip_rows, const Frame& dst, const cv::Mat1b& gray_dst,
                            HeightSpan h_dst, cv::Point2d cam_dst, const PinholeCamera& cam,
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
    const int strip_end = strip_top + strip_rows;
    const double y_lo = std::max(region.y_min_mm, std::min({bed_y(strip_top, cfg.max_height_mm),
                                                            bed_y(strip_top, cfg.min_height_mm)}));
    const double y_hi = std::min(region.y_max_mm, std::max({bed_y(strip_end, cfg.max_height_mm),
                                                            bed_y(strip_end, cfg.min_height_mm)}));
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
    // The edge guard protects heights; matching compares gray values, and
    // both frames carry alike fattening, so it is skipped here (measured:
    // the offsets do not change; the guard's work halves the match time).
    splat(src, win, SplatParams{&cam, &cfg, cam_src, 0, nullptr, &gray_src, false}, ga);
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
    const cv::Mat1b templ8 = grid_image(ga, cv::Rect(0, best_start, wide.width, best_len));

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
          SplatParams{&cam, &cfg, cam_dst, 1, nullptr, &gray_dst, false}, gb);
    // Sampling gaps stay holes here: holes take the mean gray value, which
    // adds nothing to the correlation, and filling them costs more than it helps.

    const cv::Mat1b search8 = grid_image(gb, cv::Rect(0, 0, sr.width, sr.height));
    out.match = match_template(search8, templ8, cfg.min_score);
    // Template content at grid (0,0) lies at bed (tr.x0, tr.y0) by the source
    // frame's assumed position and at (sr.x0 + shift*s) by the destination's:
    // the difference is how far the real step differs from the assumed one.
    out.step_mm += cv::Point2d(tr.x0_mm - (sr.x0_mm + out.match.shift_px.x * s),
                               tr.y0_mm - (sr.y0_mm + out.match.shift_px.y * s));
    return out;
}

// The bottom strip of frame a found in frame b, as the paper does it, or
// the top strip of frame b found in frame a: the one whose footprint lies
// nearer the middle of the bed first (over the far half of the rail the
// bottom strips look past the last bin), the other if that one fails.
PairMatch match_pair_ortho(const Frame& a, const cv::Mat1b& gray_a, HeightSpan h_a, const Frame& b,
                           const cv::Mat1b& gray_b, HeightSpan h_b, cv::Point2d cam_a, cv::Point2d cam_b,
                           const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg) {
    const int strip = std::clamp(cfg.strip_px, 8, cam.height / 2);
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
    const bool bottom_first = std::abs(bottom_y - bed_middle) <= std::abs(top_y - bed_middle);
    int rows_first = 0, rows_second = 0;
    PairMatch first = bottom_first ? bottom(rows_first) : top(rows_first);
    if (first.match.ok && rows_first * 4 >= strip * 3)
        return first;
    PairMatch second = bottom_first ? top(rows_second) : bottom(rows_second);
    if (second.match.ok && (!first.match.ok || second.match.score > first.match.score))
        return second;
    return first;
}

// The paper's match on the raw frames: frame a's bottom strip in frame b.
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

Mosaic compose_orthographic(std::span<const Frame> frames, const std::vector<cv::Mat1b>& gray,
                            const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg,
                            const std::vector<cv::Point2d>& cams) {
    Mosaic m;
    m.raster = raster_for_region(region, cfg.mm_per_px);
    const Raster& R = m.raster;
    OrthoGrid grid(R);
    const size_t n = frames.size();

    for (size_t i = 0; i < n; ++i) {
        // Each frame offers the bed rows within `average_reach_mm` of its
        // centre (at least to its neighbours' centres): their heights
        // average, and a hole in one frame's depth (an occlusion strip) is
        // filled by another that saw the point.
        const double reach = std::max(cfg.average_reach_mm,
                                      n > 1 ? std::abs(cams[std::min(i + 1, n - 1)].y - cams[i == 0 ? 0 : i - 1].y) / 2 : 0.0);
        const double y_end = R.y0_mm + R.height * R.mm_per_px_y;
        const double lo = i == 0 ? R.y0_mm : std::max(R.y0_mm, cams[i].y - reach);
        const double hi = i + 1 == n ? y_end : std::min(y_end, cams[i].y + reach);
        const cv::Rect win = frame_window(cam, cams[i], R.x0_mm, R.x0_mm + R.width * R.mm_per_px_x, lo, hi,
                                          cfg.min_height_mm, cfg.max_height_mm);
        SplatParams p{&cam, &cfg, cams[i], static_cast<uint8_t>(i), &cams, &gray[i]};
        splat(frames[i], win, p, grid);
    }
    fill_sampling_gaps(grid);
    const int reach = static_cast<int>(std::floor(cfg.fill_reach_mm / R.mm_per_px_x));
    cv::Mat1i source;
    m.filled = fill_holes(grid.height, reach, source);

    // Colour. A measured cell samples its owner (the nadir-nearest frame
    // that saw it) where the surface point projects, bilinear. A cell whose
    // height was filled or is unknown takes the nadir-nearest frame that
    // sees the point unblocked (its depth there is not much nearer); where
    // every frame's ray hits something first (the casing behind a tall cap,
    // away from the rail), it takes the colour of the cell its height was
    // filled from. Otherwise a ghost of the cap would be painted there.
    m.rgb.create(R.height, R.width, CV_8UC3);
    m.rgb.setTo(cv::Scalar::all(0));
    m.height_mm = grid.height;
    const float fx = static_cast<float>(cam.fx), fy = static_cast<float>(cam.fy);
    const float cx = static_cast<float>(cam.cx), cy = static_cast<float>(cam.cy);
    const float height_mm = static_cast<float>(cam.height_mm);
    const float unit = static_cast<float>(cam.depth_unit_mm);
    constexpr float kBlockedMm = 8.0f; // a frame's depth this much nearer: the ray is blocked
    // Samples frame fi at the surface point above cell (r, c) at height h;
    // false if the point projects outside the frame, or (when `check`) a
    // nearer surface blocks the frame's view of it.
    // (Per column and per row and frame, the bed offsets are computed once;
    // the arithmetic per cell is as it was, so the colours are too.)
    std::vector<double> col_x(static_cast<size_t>(R.width));
    for (int c = 0; c < R.width; ++c)
        col_x[static_cast<size_t>(c)] = R.x_of(c);
    std::vector<float> row_dy(n); // fy * (bed y of the row - frame's y), for the row being coloured
    auto sample = [&](size_t fi, int c, float h, bool check, cv::Vec3b& out) {
        const float inv_z = 1.0f / (height_mm - h);
        const float u = cx + fx * static_cast<float>(col_x[static_cast<size_t>(c)] - cams[fi].x) * inv_z;
        const float v = cy + row_dy[fi] * inv_z;
        if (!(u >= 0.0f && v >= 0.0f)) // then truncation is floor
            return false;
        const int u0 = static_cast<int>(u), v0 = static_cast<int>(v);
        if (u0 + 1 >= cam.width || v0 + 1 >= cam.height)
            return false;
        if (check) {
            const uint16_t d = frames[fi].depth.at<uint16_t>(static_cast<int>(v + 0.5f), static_cast<int>(u + 0.5f));
            if (d && static_cast<float>(d) * unit < height_mm - h - kBlockedMm)
                return false;
        }
        const float au = u - static_cast<float>(u0), av = v - static_cast<float>(v0);
        const cv::Mat& img = frames[fi].rgb;
        const uint8_t* p0 = img.ptr<uint8_t>(v0) + 3 * u0;
        const uint8_t* p1 = p0 + img.step[0];
        for (int ch = 0; ch < 3; ++ch) {
            const float top = p0[ch] + au * (p0[ch + 3] - p0[ch]);
            const float bot = p1[ch] + au * (p1[ch + 3] - p1[ch]);
            out[ch] = static_cast<uint8_t>(top + av * (bot - top) + 0.5f);
        }
        return true;
    };
    int unknown = 0;
    std::vector<std::pair<int, int>> hidden; // cells no frame sees unblocked
    std::vector<size_t> by_nadir(n);
    for (int r = 0; r < R.height; ++r) {
        const double y = R.y_of(r);
        for (size_t i = 0; i < n; ++i) {
            by_nadir[i] = i;
            row_dy[i] = fy * static_cast<float>(y - cams[i].y);
        }
        std::sort(by_nadir.begin(), by_nadir.end(),
                  [&](size_t a, size_t b) { return std::abs(cams[a].y - y) < std::abs(cams[b].y - y); });
        auto* out = m.rgb.ptr<cv::Vec3b>(r);
        const float* hrow = grid.height.ptr<float>(r);
        const uint8_t* orow = grid.owner.ptr<uint8_t>(r);
        for (int c = 0; c < R.width; ++c) {
            const float h = hrow[c];
            if (!std::isnan(h) && orow[c] != 255 && !m.filled.at<uint8_t>(r, c)) {
                sample(orow[c], c, h, false, out[c]);
                continue;
            }
            unknown += std::isnan(h);
            const float hh = std::isnan(h) ? 0.0f : h;
            bool done = false;
            for (size_t k = 0; k < std::min<size_t>(n, 4) && !done; ++k)
                done = sample(by_nadir[k], c, hh, true, out[c]);
            if (!done)
                hidden.emplace_back(r, c);
        }
    }
    for (const auto& [r, c] : hidden) {
        const int from = source(r, c);
        if (from >= 0)
            m.rgb.at<cv::Vec3b>(r, c) = m.rgb.at<cv::Vec3b>(from / R.width, from % R.width);
    }
    const double cells = double(R.width) * double(R.height);
    const double unknown_share = cells > 0 ? unknown / cells : 0.0;
    if (unknown_share > 0.5)
        m.warnings.push_back("no depth for " + std::to_string(static_cast<int>(unknown_share * 100)) +
                             "% of the bed: heights there are unknown");
    return m;
}

Mosaic compose_row_append(std::span<const Frame> frames, const PinholeCamera& cam, const BedRegion& region,
                          const std::vector<cv::Point2d>& cams) {
    // Frame pixel grid at the casing plane, frame 0's position as origin.
    const double sx = cam.mm_per_px_x(), sy = cam.mm_per_px_y();
    const size_t n = frames.size();
    std::vector<int> off_x(n), off_y(n);
    for (size_t i = 0; i < n; ++i) {
        off_x[i] = static_cast<int>(std::lround((cams[i].x - cams[0].x) / sx));
        off_y[i] = static_cast<int>(std::lround((cams[i].y - cams[0].y) / sy));
    }
    const int min_x = *std::min_element(off_x.begin(), off_x.end());
    const int max_x = *std::max_element(off_x.begin(), off_x.end());
    const int full_w = cam.width + (max_x - min_x);
    const int full_h = cam.height + off_y.back();
    cv::Mat rgb(full_h, full_w, CV_8UC3, cv::Scalar::all(0));
    cv::Mat1f height(full_h, full_w, kUnknown);
    int filled_to = 0; // mosaic rows below this are taken
    for (size_t i = 0; i < n; ++i) {
        // The paper appends each new frame's bottom rows below what is there.
        const int first_row = std::max(0, filled_to - off_y[i]);
        for (int v = first_row; v < cam.height; ++v) {
            const int mr = v + off_y[i];
            if (mr < 0 || mr >= full_h)
                continue;
            const auto* src = frames[i].rgb.ptr<cv::Vec3b>(v);
            const auto* dsrc = frames[i].depth.ptr<uint16_t>(v);
            auto* dst = rgb.ptr<cv::Vec3b>(mr);
            float* hdst = height.ptr<float>(mr);
            for (int u = 0; u < cam.width; ++u) {
                const int mc = u + off_x[i] - min_x;
                dst[mc] = src[u];
                hdst[mc] = dsrc[u] ? static_cast<float>(cam.height_mm - dsrc[u] * cam.depth_unit_mm) : kUnknown;
            }
        }
        filled_to = std::max(filled_to, cam.height + off_y[i]);
    }
    // Raster of the full mosaic: pixel (c, r) is at the casing-plane point of
    // frame 0's pixel (c + min_x, r) seen from frame 0's position.
    Raster full;
    full.mm_per_px_x = sx;
    full.mm_per_px_y = sy;
    full.x0_mm = cams[0].x + (min_x - cam.cx - 0.5) * sx;
    full.y0_mm = cams[0].y + (-cam.cy - 0.5) * sy;
    const int c0 = std::clamp(static_cast<int>(std::floor(full.u_of(region.x_min_mm) + 0.5)), 0, full_w);
    const int c1 = std::clamp(static_cast<int>(std::ceil(full.u_of(region.x_max_mm) + 0.5)), 0, full_w);
    const int r0 = std::clamp(static_cast<int>(std::floor(full.v_of(region.y_min_mm) + 0.5)), 0, full_h);
    const int r1 = std::clamp(static_cast<int>(std::ceil(full.v_of(region.y_max_mm) + 0.5)), 0, full_h);
    Mosaic m;
    m.method = StitchMethod::RowAppend;
    const cv::Rect crop(c0, r0, std::max(0, c1 - c0), std::max(0, r1 - r0));
    m.rgb = rgb(crop).clone();
    m.height_mm = height(crop).clone();
    m.raster = full;
    m.raster.x0_mm = full.x0_mm + c0 * sx;
    m.raster.y0_mm = full.y0_mm + r0 * sy;
    m.raster.width = crop.width;
    m.raster.height = crop.height;
    return m;
}

} // namespace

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
    // Sub-pixel peak: a parabola through the peak and its two neighbours.
    auto refine = [](float lo, float mid, float hi) {
        const float denom = lo - 2 * mid + hi;
        return std::abs(denom) > 1e-9f ? std::clamp(0.5f * (lo - hi) / denom, -0.5f, 0.5f) : 0.0f;
    };
    if (inner_x)
        out.shift_px.x += refine(result(at.y, at.x - 1), result(at.y, at.x), result(at.y, at.x + 1));
    if (inner_y)
        out.shift_px.y += refine(result(at.y - 1, at.x), result(at.y, at.x), result(at.y + 1, at.x));
    out.ok = true;
    return out;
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

Mosaic stitch(std::span<const Frame> frames, const PinholeCamera& camera, const BedRegion& region,
              const StitchConfig& config) {
    if (frames.empty())
        throw std::invalid_argument("stitch: no frames");
    if (frames.size() > 255)
        throw std::invalid_argument("stitch: more than 255 frames");
    validate_frames(frames, camera);

    const size_t n = frames.size();
    std::vector<cv::Point2d> reported(n);
    for (size_t i = 0; i < n; ++i)
        reported[i] = {0.0, frames[i].rail_mm};

    // The orthographic method needs gray only where the bed region can
    // appear (any plausible height, the edge guard's reach beside it), about
    // half the frame; the paper's matches strips the frame's full width.
    cv::Rect band(0, 0, camera.width, camera.height);
    if (config.method == StitchMethod::Orthographic) {
        const double z_near = camera.height_mm - config.max_height_mm;
        const double reach_px = std::max(std::abs(region.x_min_mm), std::abs(region.x_max_mm)) * camera.fx / z_near;
        const int margin = config.edge_guard_px + 12;
        const int col0 = std::clamp(static_cast<int>(camera.cx - reach_px) - margin, 0, camera.width);
        const int col1 = std::clamp(static_cast<int>(camera.cx + reach_px) + margin, col0, camera.width);
        band = cv::Rect(col0, 0, col1 - col0, camera.height);
    }
    std::vector<cv::Mat1b> gray(n);
    for (size_t i = 0; i < n; ++i) {
        gray[i].create(camera.height, camera.width);
        gray[i].setTo(0);
        cv::Mat dst = gray[i](band);
        cv::cvtColor(frames[i].rgb(band), dst, cv::COLOR_BGR2GRAY);
    }

    std::vector<HeightSpan> spans(n, HeightSpan{config.min_height_mm, config.max_height_mm});
    if (config.method == StitchMethod::Orthographic)
        for (size_t i = 0; i < n; ++i)
            spans[i] = frame_heights(frames[i], band, camera, config);

    std::vector<PairOffset> pairs(n - 1);
    std::vector<double> step_x(n - 1), step_y(n - 1);
    std::vector<uint8_t> use(n - 1);
    std::vector<std::string> warnings;
    for (size_t i = 0; i + 1 < n; ++i) {
        const PairMatch pm = config.method == StitchMethod::Orthographic
                                 ? match_pair_ortho(frames[i], gray[i], spans[i], frames[i + 1], gray[i + 1],
                                                    spans[i + 1], reported[i], reported[i + 1], camera, region,
                                                    config)
                                 : match_pair_frames(gray[i], gray[i + 1], reported[i], reported[i + 1], camera,
                                                     config);
        PairOffset& po = pairs[i];
        const cv::Point2d predicted = reported[i + 1] - reported[i];
        po.predicted_px = {predicted.x * camera.fx / camera.height_mm, predicted.y * camera.fy / camera.height_mm};
        po.score = pm.match.score;
        po.fell_back = !pm.match.ok;
        po.reason = pm.match.reason;
        const cv::Point2d step = po.fell_back ? predicted : pm.step_mm;
        po.offset_px = {step.x * camera.fx / camera.height_mm, step.y * camera.fy / camera.height_mm};
        step_x[i] = step.x;
        step_y[i] = step.y;
        use[i] = !po.fell_back;
        if (po.fell_back)
            warnings.push_back("frames " + std::to_string(i) + "-" + std::to_string(i + 1) +
                               ": using the rail's offset (" + po.reason + ")");
    }

    std::vector<double> rep_x(n), rep_y(n);
    for (size_t i = 0; i < n; ++i) {
        rep_x[i] = reported[i].x;
        rep_y[i] = reported[i].y;
    }
    const auto xs = solve_positions(rep_x, step_x, use, config.rail_sigma_mm, config.match_sigma_mm);
    const auto ys = solve_positions(rep_y, step_y, use, config.rail_sigma_mm, config.match_sigma_mm);
    std::vector<cv::Point2d> cams(n);
    for (size_t i = 0; i < n; ++i)
        cams[i] = {xs[i], ys[i]};

    Mosaic m = config.method == StitchMethod::Orthographic
                   ? compose_orthographic(frames, gray, camera, region, config, cams)
                   : compose_row_append(frames, camera, region, cams);
    m.pairs = std::move(pairs);
    m.camera_mm = std::move(cams);
    warnings.insert(warnings.end(), m.warnings.begin(), m.warnings.end());
    m.warnings = std::move(warnings);
    return m;
}

cv::Mat mosaic_depth_image(const Mosaic& mosaic, const PinholeCamera& camera) {
    cv::Mat out(mosaic.height_mm.size(), CV_16UC1, cv::Scalar(0));
    for (int r = 0; r < out.rows; ++r) {
        const float* h = mosaic.height_mm.ptr<float>(r);
        auto* d = out.ptr<uint16_t>(r);
        for (int c = 0; c < out.cols; ++c)
            if (!std::isnan(h[c]))
                d[c] = cv::saturate_cast<uint16_t>((camera.height_mm - h[c]) / camera.depth_unit_mm);
    }
    return out;
}

} // namespace capwatch::pipeline
