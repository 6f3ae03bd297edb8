// capwatch's own method: the structure mask, cap foreground, the
// height-ordered flood, and the validation of its instances.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <map>
#include <queue>
#include <cstdio>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <unordered_map>
#include <set>

namespace capwatch::pipeline {
using namespace detail;

// --- our method --------------------------------------------------------------

namespace {

// structure_mask's level test over one row: whether the surface at each
// column is a tall level ridge along x (lx) and along y (ly). The surface
// falls away from a rim on at least one side (a cap may stand beside it on
// the other); a line along the valleys of a pack of caps is level too, but
// caps rise on both sides. The rows come from a copy with a replicated
// border of `side` (so no neighbour needs clamping) and do not alias the
// outputs (__restrict, a GCC and Clang extension): without both, GCC does
// not vectorise this loop (measured: it was 9.5 ms of a dense mosaic's
// segmentation).
void level_row(const float* __restrict row, const float* __restrict up2, const float* __restrict down2,
               const float* __restrict up_side, const float* __restrict down_side, int w, int side, float tall,
               float level, uint8_t* __restrict lx, uint8_t* __restrict ly) {
    for (int x = 0; x < w; ++x) {
        const float v = row[x];
        const bool is_tall = v > tall;
        const bool ridge_x = (up_side[x] - v < level) | (down_side[x] - v < level);
        const bool ridge_y = (row[x - side] - v < level) | (row[x + side] - v < level);
        const bool flat_x = (std::abs(row[x - 2] - v) < level) & (std::abs(row[x + 2] - v) < level);
        const bool flat_y = (std::abs(up2[x] - v) < level) & (std::abs(down2[x] - v) < level);
        lx[x] = (is_tall & ridge_x & flat_x) ? 255 : 0;
        ly[x] = (is_tall & ridge_y & flat_y) ? 255 : 0;
    }
}

} // namespace

cv::Mat1b structure_mask(const cv::Mat1f& raw_height, double mm_per_px, const SegmentConfig& config) {
    cv::Mat1b structure = cv::Mat1b::zeros(raw_height.size());
    if (raw_height.empty())
        return structure;
    // Level is judged on smoothed heights: stereo noise of a few tenths of
    // a millimetre per pixel would break every run.
    // Below the casing (the floor beside a bin) counts as casing, or the
    // blur would drag a rim's top down toward the floor 300 mm below.
    cv::Mat1f height = cv::max(raw_height, 0.0f);
    const int box = odd_at_least_3(5.0 / mm_per_px); // a 5 mm box: about a Gaussian of 1.5 mm
    cv::blur(height, height, cv::Size(box, box));
    // Rims and walls are long and level; a row of caps rises and falls.
    // A pixel is level along x (or y) when the height 2 px either side
    // differs by less than the level step; runs of tall level pixels longer
    // than any cap are structure.
    const int run = std::max(3, static_cast<int>(std::lround(config.structure_run_mm / mm_per_px)));
    const auto level = static_cast<float>(config.structure_level_mm);
    const auto tall = static_cast<float>(config.min_cap_edge_mm);
    const int w = height.cols, h = height.rows;
    const int side = std::max(2, static_cast<int>(std::lround(6.0 / mm_per_px)));
    cv::Mat1b level_x(height.size()), level_y(height.size());
    cv::Mat1f padded; // replicated border: the neighbour of a border pixel is itself, as clamping would give
    cv::copyMakeBorder(height, padded, side, side, side, side, cv::BORDER_REPLICATE);
    const auto at = [&](int y) { return padded.ptr<float>(y + side) + side; };
    for (int y = 0; y < h; ++y)
        level_row(at(y), at(y - 2), at(y + 2), at(y - side), at(y + side), w, side, tall, level,
                  level_x.ptr<uint8_t>(y), level_y.ptr<uint8_t>(y));
    // Runs of `run` or more, whose height stays within `span` over their
    // whole length (a rim does; a line through a pack of caps only stays
    // locally level): an opening by a line with a height condition, one
    // pass per row and column (cv::morphologyEx costs O(run) per pixel).
    const float span = 4.0f * level;
    auto accept = [&](int start, int end, auto&& height_at, auto&& mark) {
        if (end - start < run)
            return;
        float lo = 1e9f, hi = -1e9f;
        for (int k = start; k < end; ++k) {
            lo = std::min(lo, height_at(k));
            hi = std::max(hi, height_at(k));
        }
        if (hi - lo < span)
            for (int k = start; k < end; ++k)
                mark(k);
    };
    for (int y = 0; y < h; ++y) {
        const uint8_t* row = level_x.ptr<uint8_t>(y);
        for (int x = 0; x < w;) {
            if (!row[x]) {
                ++x;
                continue;
            }
            int end = x;
            while (end < w && row[end])
                ++end;
            accept(x, end, [&](int k) { return height(y, k); }, [&](int k) { structure(y, k) = 255; });
            x = end;
        }
    }
    std::vector<int> run_start(static_cast<size_t>(w), -1);
    for (int y = 0; y <= h; ++y)
        for (int x = 0; x < w; ++x) {
            const bool on = y < h && level_y(y, x);
            int& start = run_start[static_cast<size_t>(x)];
            if (on && start < 0)
                start = y;
            if (!on && start >= 0) {
                accept(start, y, [&](int k) { return height(k, x); }, [&](int k) { structure(k, x) = 255; });
                start = -1;
            }
        }
    if (cv::countNonZero(structure) == 0)
        return structure;
    // The whole of a rim: the tall surface at the runs' own level that is
    // connected to them (its corners and broken stretches are not long
    // runs). A cap beside a rim stays apart: its edge stands lower.
    std::vector<float> levels;
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            if (structure(y, x))
                levels.push_back(height(y, x));
    const float rim_level = static_cast<float>(median_of(levels));
    const float band = 3.0f * level + 1.0f;
    // Grown no farther than a rim is wide, so it cannot creep along the
    // sides of caps that happen to stand as tall.
    const int reach = std::max(1, static_cast<int>(std::lround(config.structure_reach_mm / mm_per_px)));
    std::vector<std::pair<int, int>> queue; // pixel, steps from a run
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            if (structure(y, x))
                queue.emplace_back(y * w + x, 0);
    const float* hp = height.ptr<float>(0);
    uint8_t* sp = structure.ptr<uint8_t>(0);
    for (size_t k = 0; k < queue.size(); ++k) {
        const auto [i, steps] = queue[k];
        if (steps >= reach)
            continue;
        const int x = i % w, y = i / w;
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
                const int qx = x + dx, qy = y + dy;
                if (qx < 0 || qy < 0 || qx >= w || qy >= h)
                    continue;
                const int q = qy * w + qx;
                if (!sp[q] && std::abs(hp[q] - rim_level) < band) {
                    sp[q] = 255;
                    queue.emplace_back(q, steps + 1);
                }
            }
    }
    // Its walls: a couple of millimetres either side.
    const int grow = odd_at_least_3(4.0 / mm_per_px);
    cv::dilate(structure, structure, cv::getStructuringElement(cv::MORPH_RECT, {grow, grow}));
    return structure;
}

cv::Mat1b cap_foreground(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                         const StageHook& hook) {
    cv::Mat1b fg = cv::Mat1b::zeros(pre.height.size());
    if (pre.height.empty())
        return fg;
    const double gray_min = pre.casing_gray + config.cap_colour_share * (pre.cap_gray - pre.casing_gray);
    const auto edge = static_cast<float>(config.min_cap_edge_mm);
    for (int y = 0; y < fg.rows; ++y)
        for (int x = 0; x < fg.cols; ++x)
            fg(y, x) = pre.height(y, x) > edge && pre.gray(y, x) > gray_min ? 255 : 0;
    const cv::Mat1b structure = structure_mask(pre.height, mm_per_px, config);
    if (hook)
        hook("structure");
    fg.setTo(0, structure);
    // Lone bright specks and one-pixel spurs are not caps.
    cv::morphologyEx(fg, fg, cv::MORPH_OPEN, cv::getStructuringElement(cv::MORPH_ELLIPSE, {3, 3}));
    // Small holes (a dark fleck, pixels without depth inside a cap) belong
    // to it; a larger one is casing enclosed by a ring of caps.
    cv::Mat1b outside;
    cv::copyMakeBorder(fg, outside, 1, 1, 1, 1, cv::BORDER_CONSTANT, 0);
    cv::floodFill(outside, cv::Point(0, 0), 255);
    const cv::Mat1b holes = ~outside(cv::Rect(1, 1, fg.cols, fg.rows));
    if (cv::countNonZero(holes) > 0) {
        cv::Mat1i cc;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(holes, cc, stats, centroids, 4, CV_32S);
        const double max_hole_px = config.max_hole_mm2 / (mm_per_px * mm_per_px);
        for (int y = 0; y < fg.rows; ++y)
            for (int x = 0; x < fg.cols; ++x)
                if (const int c = cc(y, x); c > 0 && c < n && stats.at<int>(c, cv::CC_STAT_AREA) <= max_hole_px)
                    fg(y, x) = 255;
    }
    return fg;
}

cv::Mat flood_instances(const cv::Mat1f& height, const cv::Mat1b& mask, const SegmentConfig& config, int* markers) {
    cv::Mat1i labels = cv::Mat1i::zeros(height.size());
    if (markers)
        *markers = 0;
    if (height.empty())
        return labels;
    // Every local maximum inside the mask seeds a basin.
    cv::Mat1f dilated;
    // A 5x5 window: maxima closer than 2 px are one peak anyway (their
    // dynamic is nil), and fewer seeds mean fewer basins to merge.
    cv::dilate(height, dilated, cv::getStructuringElement(cv::MORPH_RECT, {5, 5}));
    int next = 0;
    std::vector<float> peak{0.0f};
    for (int y = 0; y < height.rows; ++y)
        for (int x = 0; x < height.cols; ++x)
            if (mask(y, x) && height(y, x) >= dilated(y, x)) {
                labels(y, x) = ++next;
                peak.push_back(height(y, x));
            }
    if (!next)
        return labels;
    // Flood from the tops down; where two basins meet, remember the highest
    // meeting level (the saddle).
    cv::Mat1f cost = -height;
    std::unordered_map<uint64_t, float> saddle;
    PriorityFlood flood(cost, 0.05f);
    const float* h = height.ptr<float>(0);
    flood.run(
        labels, [&](int q, int) { return mask.ptr<uint8_t>(0)[q] != 0; },
        [&](int p, int q, int a, int b) {
            const uint64_t key = a < b ? (uint64_t(a) << 32 | uint32_t(b)) : (uint64_t(b) << 32 | uint32_t(a));
            const float s = std::min(h[p], h[q]);
            auto [it, fresh] = saddle.try_emplace(key, s);
            if (!fresh)
                it->second = std::max(it->second, s);
        });
    // h-maxima by a merge tree: in falling saddle order, a basin whose peak
    // stands less than the dynamic above the saddle joins its neighbour.
    std::vector<std::pair<float, uint64_t>> order;
    order.reserve(saddle.size());
    for (const auto& [key, s] : saddle)
        order.emplace_back(s, key);
    std::sort(order.begin(), order.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
    UnionFind uf(next + 1);
    for (const auto& [s, key] : order) {
        const int a = uf.find(static_cast<int>(key >> 32)), b = uf.find(static_cast<int>(key & 0xffffffffu));
        if (a == b)
            continue;
        if (std::min(peak[static_cast<size_t>(a)], peak[static_cast<size_t>(b)]) - s < config.min_dynamic_mm) {
            const int keep = peak[static_cast<size_t>(a)] >= peak[static_cast<size_t>(b)] ? a : b;
            const int gone = keep == a ? b : a;
            uf.parent[static_cast<size_t>(gone)] = keep;
        }
    }
    // Second pass, by shape: of two basins whose dynamic is still modest,
    // a union that is one disc is one cap with a bump of depth noise on its
    // side; two touching caps leave a waist (lower solidity).
    if (config.shape_dynamic_mm > config.min_dynamic_mm) {
        std::vector<std::vector<int>> pixels(static_cast<size_t>(next) + 1);
        const int* lab = labels.ptr<int>(0);
        for (int i = 0, n = labels.rows * labels.cols; i < n; ++i)
            if (lab[i] > 0)
                pixels[static_cast<size_t>(uf.find(lab[i]))].push_back(i);
        const int w = labels.cols;
        auto solidity_of_union = [&](const std::vector<int>& a, const std::vector<int>& b) {
            int x0 = INT32_MAX, y0 = INT32_MAX, x1 = -1, y1 = -1;
            for (const auto* list : {&a, &b})
                for (const int i : *list) {
                    x0 = std::min(x0, i % w);
                    x1 = std::max(x1, i % w);
                    y0 = std::min(y0, i / w);
                    y1 = std::max(y1, i / w);
                }
            cv::Mat1b m = cv::Mat1b::zeros(y1 - y0 + 3, x1 - x0 + 3);
            for (const auto* list : {&a, &b})
                for (const int i : *list)
                    m(i / w - y0 + 1, i % w - x0 + 1) = 255;
            return solidity_of(m);
        };
        auto low_dynamic = [&](size_t a, size_t b, float s) {
            return std::min(peak[a], peak[b]) - s < config.shape_dynamic_mm;
        };
        auto join = [&](size_t a, size_t b) {
            const size_t keep = peak[a] >= peak[b] ? a : b, gone = keep == a ? b : a;
            uf.parent[gone] = static_cast<int>(keep);
            pixels[keep].insert(pixels[keep].end(), pixels[gone].begin(), pixels[gone].end());
            pixels[gone].clear();
            return keep;
        };
        // The basins next to `a` as they stand now, through a low-dynamic saddle.
        auto neighbours_of = [&](size_t a) {
            std::set<size_t> out;
            for (const auto& [s, key] : order) {
                const auto x = static_cast<size_t>(uf.find(static_cast<int>(key >> 32)));
                const auto y = static_cast<size_t>(uf.find(static_cast<int>(key & 0xffffffffu)));
                if (x != y && (x == a || y == a) && low_dynamic(x, y, s))
                    out.insert(x == a ? y : x);
            }
            return out;
        };
        for (const auto& [s, key] : order) {
            const auto a = static_cast<size_t>(uf.find(static_cast<int>(key >> 32)));
            const auto b = static_cast<size_t>(uf.find(static_cast<int>(key & 0xffffffffu)));
            if (a == b || !low_dynamic(a, b, s))
                continue;
            if (solidity_of_union(pixels[a], pixels[b]) >= config.merge_solidity) {
                join(a, b);
                continue;
            }
            // Not a disc as a pair, but maybe with a third: stereo leaves
            // flat patches on a big cap's top (a crater under a highlight
            // wider than the driver's repair, a stretch read at a
            // neighbour's level), which flood as a middle and pieces of its
            // ring, and any two of them miss the third's bite out of the disc.
            std::set<size_t> around = neighbours_of(a);
            around.merge(neighbours_of(b));
            std::vector<int> ab = pixels[a];
            ab.insert(ab.end(), pixels[b].begin(), pixels[b].end());
            size_t third = 0; // 0 is no basin
            double best = config.merge_solidity;
            for (const size_t c : around) {
                if (c == a || c == b)
                    continue;
                if (const double solidity = solidity_of_union(ab, pixels[c]); solidity >= best) {
                    best = solidity;
                    third = c;
                }
            }
            if (third)
                join(join(a, b), third);
        }
    }
    std::vector<int> root(static_cast<size_t>(next) + 1, 0);
    for (int l = 1; l <= next; ++l)
        root[static_cast<size_t>(l)] = uf.find(l);
    const int count = compact_labels(labels, root);
    if (markers)
        *markers = count;
    return labels;
}

// --- the flood and its validation, end to end ---------------------------------

namespace detail {

cv::Mat segment_watershed(const Preprocessed& pre, const Raster& raster, double mm_per_px,
                          const SegmentConfig& config, const StageHook& hook, Segmentation& out) {
    const cv::Mat1b fg = cap_foreground(pre, mm_per_px, config, hook);
    if (hook)
        hook("foreground");
    cv::Mat1f smoothed;
    const double sigma_px = config.smooth_sigma_mm / mm_per_px;
    cv::GaussianBlur(pre.height, smoothed, cv::Size(odd_at_least_3(4.0 * sigma_px), odd_at_least_3(4.0 * sigma_px)),
                     sigma_px);
    // The flood runs on height plus distance to the foreground's edge: a
    // cap's centre is both its top and its innermost point, so the sum keeps
    // one peak per cap where correlated depth noise puts bumps on its dome,
    // and both terms dip at the crease or waist between touching caps.
    if (config.edge_distance_weight > 0) {
        cv::Mat1f dist;
        cv::distanceTransform(fg, dist, cv::DIST_L2, cv::DIST_MASK_3); // a shaping term: 3x3 chamfer will do
        // Capped, so that inside a large patch of touching caps (no casing
        // near) the heights alone decide, not the patch's own centre.
        const double cap_px = config.edge_distance_cap_mm / mm_per_px;
        cv::min(dist, cap_px, dist);
        smoothed += dist * (config.edge_distance_weight * mm_per_px);
    }
    out.height = pre.height;
    out.flood_height = smoothed;
    out.foreground = fg;
    cv::Mat1i labels = flood_instances(smoothed, fg, config, &out.markers);
    if (hook)
        hook("flood");
    // Validation: specks, then shapes that are not domes. (The flood's
    // basins are connected by construction, and the foreground has no holes.)
    const int min_px = min_cap_px(raster, config);
    const int count = max_label(labels);
    std::vector<CapMeasurement> caps = measure_caps(labels, pre.height, raster);
    std::vector<int> keep(static_cast<size_t>(count) + 1, 0);
    for (int l = 1; l <= count; ++l) {
        CapMeasurement& c = caps[static_cast<size_t>(l - 1)];
        if (c.area_px < min_px) {
            out.rejected += c.area_px > 0;
            continue;
        }
        const bool dome = c.height_mm - c.outline_height_mm >= config.min_dome_mm;
        const bool round = c.feret_mm <= config.max_elongation * c.visible_diameter_mm;
        const bool sized = c.visible_diameter_mm <= 1.5 * config.max_cap_diameter_mm;
        if (dome && round && sized) {
            keep[static_cast<size_t>(l)] = l;
            c.label = static_cast<int>(out.caps.size()) + 1;
            out.caps.push_back(c);
        } else {
            ++out.rejected;
        }
    }
    // A rejected instance becomes casing, so the caps beside it are measured
    // again: their outline is free there now, not hidden.
    cv::Mat1b rejected_px(labels.size(), uint8_t{0});
    for (int y = 0; y < labels.rows; ++y)
        for (int x = 0; x < labels.cols; ++x)
            if (const int l = labels(y, x); l > 0 && keep[static_cast<size_t>(l)] == 0)
                rejected_px(y, x) = 255;
    compact_labels(labels, keep);
    out.labels = labels;
    remeasure(out, {}, rejected_px, raster);
    if (hook)
        hook("validate");
    return labels;
}

} // namespace detail

} // namespace capwatch::pipeline
