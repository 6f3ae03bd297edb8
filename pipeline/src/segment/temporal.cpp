// Stages that use the previous scan: the temporal split and the re-claim.
// Mushrooms do not move, so what the last scan told apart stays apart.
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

namespace capwatch::pipeline {
using namespace detail;

int split_by_previous(Segmentation& seg, const cv::Mat& previous_labels, const std::vector<char>& established,
                      const Raster& raster, const SegmentConfig& config) {
    if (previous_labels.empty() || seg.labels.empty() || previous_labels.size() != seg.labels.size() ||
        seg.flood_height.empty() || seg.caps.empty())
        return 0;
    cv::Mat1i labels = seg.labels;
    const cv::Mat1i prev = previous_labels;
    const int w = labels.cols, h = labels.rows;
    const int min_px = min_cap_px(raster, config);
    // Overlap of each instance with each previous one, and the previous areas.
    std::unordered_map<uint64_t, int> inter;
    std::unordered_map<int, int> prev_area;
    for (int y = 0; y < h; ++y) {
        const int* cr = labels.ptr<int>(y);
        const int* pr = prev.ptr<int>(y);
        for (int x = 0; x < w; ++x) {
            if (pr[x] > 0)
                ++prev_area[pr[x]];
            if (cr[x] > 0 && pr[x] > 0)
                ++inter[uint64_t(uint32_t(cr[x])) << 32 | uint32_t(pr[x])];
        }
    }
    // Instances that hold most of two or more previous caps; or touching
    // instances that do together, where the flood drew the line between
    // them through a previous cap (on stereo's flat patches it can wander
    // deep into a neighbour, leaving no instance with most of that cap).
    const int count = static_cast<int>(seg.caps.size());
    UnionFind group(count + 1);
    // Instances that each hold a quarter of one previous cap or more are
    // one group; its root is its lowest label, whatever the order below.
    std::unordered_map<int, int> holder; // previous label -> an instance holding a quarter of it
    for (const auto& [key, n] : inter) {
        const int cur = static_cast<int>(key >> 32), p = static_cast<int>(key & 0xffffffffu);
        if (prev_area[p] < min_px || 4 * n < prev_area[p])
            continue;
        const auto [it, fresh] = holder.try_emplace(p, cur);
        if (fresh)
            continue;
        const int a = group.find(it->second), b = group.find(cur);
        group.parent[static_cast<size_t>(std::max(a, b))] = std::min(a, b);
    }
    std::map<int, std::vector<int>> members; // group root -> its instances
    for (int l = 1; l <= count; ++l)
        members[group.find(l)].push_back(l);
    std::unordered_map<uint64_t, int> group_inter;
    for (const auto& [key, n] : inter)
        group_inter[uint64_t(uint32_t(group.find(static_cast<int>(key >> 32)))) << 32 | (key & 0xffffffffu)] += n;
    std::map<int, std::vector<int>> covered; // group root -> previous labels it holds
    for (const auto& [key, n] : group_inter) {
        const int g = static_cast<int>(key >> 32), p = static_cast<int>(key & 0xffffffffu);
        const int pa = prev_area[p];
        if (pa >= min_px && 2 * n >= pa)
            covered[g].push_back(p);
    }
    int next_label = count + 1;
    int splits = 0;
    std::vector<int> changed;
    const LabelBoxes boxes = label_boxes(labels, count);
    std::vector<int> root_of(static_cast<size_t>(count) + 1, 0);
    for (int l = 1; l <= count; ++l)
        root_of[static_cast<size_t>(l)] = group.find(l);
    // Not a structured binding: clang 14 (make fuzz) cannot capture one in
    // the lambda below.
    for (auto& entry : covered) {
        const auto cur = entry.first;
        auto& prevs = entry.second;
        const std::vector<int>& mine = members[cur];
        // Never fewer pieces than instances: this stage only takes apart.
        if (prevs.size() < 2 || prevs.size() < mine.size())
            continue;
        std::sort(prevs.begin(), prevs.end());
        cv::Rect box = boxes.box[static_cast<size_t>(mine.front())];
        for (const int l : mine)
            box |= boxes.box[static_cast<size_t>(l)];
        // (Labels past `count` are pieces of groups already split.)
        const auto in_group = [&](int l) { return l > 0 && l <= count && root_of[static_cast<size_t>(l)] == cur; };
        // Markers: each previous cap's pixels inside the instance, less a
        // one-pixel rim where it touched its neighbour.
        cv::Mat1i piece(box.size(), 0);
        for (size_t k = 0; k < prevs.size(); ++k) {
            cv::Mat1b m(box.size(), uint8_t{0});
            for (int y = 0; y < box.height; ++y)
                for (int x = 0; x < box.width; ++x)
                    m(y, x) = in_group(labels(box.y + y, box.x + x)) && prev(box.y + y, box.x + x) == prevs[k] ? 255 : 0;
            cv::Mat1b eroded;
            cv::erode(m, eroded, cv::Mat());
            if (cv::countNonZero(eroded) > 0)
                m = eroded;
            piece.setTo(static_cast<int>(k) + 1, m);
        }
        // Marker watershed inside the instance: highest flood surface first
        // (each dome fills from its top), so the pieces meet in the valleys.
        struct Item {
            float level;
            int index;
            bool operator<(const Item& o) const { return level < o.level; }
        };
        std::priority_queue<Item> queue;
        const auto inside = [&](int x, int y) {
            return x >= 0 && y >= 0 && x < box.width && y < box.height && in_group(labels(box.y + y, box.x + x));
        };
        const auto push_neighbours = [&](int x, int y) {
            static constexpr int d[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
            for (const auto& dd : d) {
                const int nx = x + dd[0], ny = y + dd[1];
                if (inside(nx, ny) && piece(ny, nx) == 0)
                    queue.push({seg.flood_height(box.y + ny, box.x + nx), ny * box.width + nx});
            }
        };
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (piece(y, x) > 0)
                    push_neighbours(x, y);
        while (!queue.empty()) {
            const Item it = queue.top();
            queue.pop();
            const int x = it.index % box.width, y = it.index / box.width;
            if (piece(y, x) != 0)
                continue;
            // The piece of the first assigned 4-neighbour, in a fixed order.
            int from = 0;
            if (x + 1 < box.width && piece(y, x + 1) > 0)
                from = piece(y, x + 1);
            else if (x > 0 && piece(y, x - 1) > 0)
                from = piece(y, x - 1);
            else if (y + 1 < box.height && piece(y + 1, x) > 0)
                from = piece(y + 1, x);
            else if (y > 0 && piece(y - 1, x) > 0)
                from = piece(y - 1, x);
            piece(y, x) = from;
            push_neighbours(x, y);
        }
        std::vector<int> area(prevs.size() + 1, 0);
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y))
                    ++area[static_cast<size_t>(piece(y, x))];
        if (area[0] > 0 || std::any_of(area.begin() + 1, area.end(), [&](int a) { return a < min_px; }))
            continue; // a piece too small to be a cap (or cut off): keep the instance whole
        // A piece of a cap not yet established must be a dome of its own
        // here too: its top at least split_min_dynamic_mm above the highest
        // point where it meets another piece. (A cap the previous scan cut
        // in two has the cut across its top: the new piece has no dynamic,
        // and the cap stays whole, so an over-split does not live on.)
        std::vector<float> peak(prevs.size() + 1, -1e9f), saddle(prevs.size() + 1, -1e9f);
        std::map<std::pair<int, int>, float> pair_saddle; // (lower piece, higher piece) -> highest meeting level
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x) {
                if (!inside(x, y))
                    continue;
                const int k = piece(y, x);
                const float level = seg.flood_height(box.y + y, box.x + x);
                peak[static_cast<size_t>(k)] = std::max(peak[static_cast<size_t>(k)], level);
                static constexpr int d[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
                for (const auto& dd : d) {
                    const int nx = x + dd[0], ny = y + dd[1];
                    if (!inside(nx, ny) || piece(ny, nx) == k)
                        continue;
                    saddle[static_cast<size_t>(k)] = std::max(saddle[static_cast<size_t>(k)], level);
                    const auto key = std::minmax(k, piece(ny, nx));
                    auto [it, fresh] = pair_saddle.try_emplace(key, level);
                    if (!fresh)
                        it->second = std::max(it->second, level);
                }
            }
        bool domes = true;
        for (size_t k = 1; k <= prevs.size(); ++k) {
            const auto p = static_cast<size_t>(prevs[k - 1]);
            const bool vouched = p < established.size() && established[p];
            domes = domes && (vouched || peak[k] - saddle[k] >= config.split_min_dynamic_mm);
        }
        if (!domes)
            continue;
        // Two pieces that together are one disc are one cap, as the flood's
        // shape pass has it, established or not. Stereo's flat-topped big
        // caps flood in pieces now and then, and a split made once would
        // live on (tuning seeds 313, 316 and 317: every pair of touching
        // instances whose union passed merge_solidity was one cap cut in two).
        bool one_disc = false;
        for (const auto& [pair, level] : pair_saddle) {
            const auto [a, b] = pair;
            if (one_disc || std::min(peak[static_cast<size_t>(a)], peak[static_cast<size_t>(b)]) - level >=
                                config.shape_dynamic_mm)
                continue;
            cv::Mat1b both(box.height + 2, box.width + 2, uint8_t{0});
            for (int y = 0; y < box.height; ++y)
                for (int x = 0; x < box.width; ++x)
                    if (inside(x, y) && (piece(y, x) == a || piece(y, x) == b))
                        both(y + 1, x + 1) = 255;
            one_disc = solidity_of(both) >= config.merge_solidity;
        }
        if (one_disc)
            continue;
        // And each piece is shaped like a cap, as the flood's instances must
        // be (a sliver cut off a cap's side is not one).
        cv::Mat1i crop(box.size(), 0);
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y))
                    crop(y, x) = piece(y, x);
        bool shaped = true;
        for (const CapMeasurement& m : measure_caps(crop, seg.height(box), sub_raster(raster, box)))
            shaped = shaped && m.feret_mm <= config.max_elongation * m.visible_diameter_mm &&
                     m.visible_diameter_mm <= 1.5 * config.max_cap_diameter_mm;
        if (!shaped)
            continue;
        // The pieces take the group's labels first, then new ones.
        std::vector<int> label_of(prevs.size() + 1, 0);
        for (size_t k = 1; k <= prevs.size(); ++k) {
            label_of[k] = k <= mine.size() ? mine[k - 1] : next_label++;
            changed.push_back(label_of[k]);
        }
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y))
                    labels(box.y + y, box.x + x) = label_of[static_cast<size_t>(piece(y, x))];
        ++splits;
    }
    if (splits == 0)
        return 0;
    // No pixel became casing, so only the split instances' measurements change.
    seg.labels = labels;
    remeasure(seg, changed, cv::Mat1b(), raster);
    seg.split_by_previous += splits;
    return splits;
}

int reclaim_previous(Segmentation& seg, const cv::Mat& previous_labels, const Raster& raster,
                     const SegmentConfig& config) {
    if (previous_labels.empty() || seg.labels.empty() || previous_labels.size() != seg.labels.size() ||
        seg.height.empty() || seg.foreground.size() != seg.labels.size())
        return 0;
    cv::Mat1i labels = seg.labels.clone();
    const cv::Mat1i prev = previous_labels;
    const cv::Mat1f& height = seg.height;
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    const int min_px = min_cap_px(raster, config);
    const int prev_count = max_label(prev);
    if (prev_count <= 0)
        return 0;
    // Per previous cap: its pixels that are cap foreground now (cap colour,
    // cap height, not a rim) and in no instance.
    const LabelBoxes boxes = label_boxes(prev, prev_count);
    std::vector<int> free_px(static_cast<size_t>(prev_count) + 1, 0);
    const auto is_free = [&](int y, int x) { return labels(y, x) == 0 && seg.foreground(y, x) != 0; };
    for (int y = 0; y < prev.rows; ++y)
        for (int x = 0; x < prev.cols; ++x)
            if (prev(y, x) > 0 && is_free(y, x))
                ++free_px[static_cast<size_t>(prev(y, x))];
    const int grow_px = std::max(0, static_cast<int>(std::lround(config.reclaim_grow_mm / mm_per_px)));
    constexpr float kAboveTopMm = 0.5f; // growth stays below the cap's own top (not up a neighbour's flank)
    int next_label = static_cast<int>(seg.caps.size()) + 1;
    int reclaimed = 0;
    std::vector<int> added;
    cv::Mat1b taken(labels.size(), uint8_t{0});
    for (int p = 1; p <= prev_count; ++p) {
        const auto pi = static_cast<size_t>(p);
        const int area = boxes.area[pi];
        // Only a cap still standing where it stood that no instance holds
        // even in part (a merge is split_by_previous's).
        if (area < min_px || 4 * free_px[pi] < 3 * area)
            continue;
        const cv::Rect box = (boxes.box[pi] + cv::Size(2 * grow_px, 2 * grow_px) - cv::Point(grow_px, grow_px)) &
                             cv::Rect(0, 0, labels.cols, labels.rows);
        cv::Mat1b piece(box.size(), uint8_t{0});
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (prev(box.y + y, box.x + x) == p && is_free(box.y + y, box.x + x))
                    piece(y, x) = 255;
        // Its largest 8-connected part.
        cv::Mat1i parts;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(piece, parts, stats, centroids, 8, CV_32S);
        int best = 0;
        for (int k = 1; k < n; ++k)
            if (best == 0 || stats.at<int>(k, cv::CC_STAT_AREA) > stats.at<int>(best, cv::CC_STAT_AREA))
                best = k;
        if (best == 0 || stats.at<int>(best, cv::CC_STAT_AREA) < min_px)
            continue;
        piece = parts == best;
        float top = -1e9f;
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (piece(y, x))
                    top = std::max(top, height(box.y + y, box.x + x));
        for (int g = 0; g < grow_px; ++g) {
            cv::Mat1b grown;
            cv::dilate(piece, grown, cv::Mat());
            for (int y = 0; y < box.height; ++y)
                for (int x = 0; x < box.width; ++x)
                    if (grown(y, x) && !piece(y, x) && is_free(box.y + y, box.x + x) &&
                        height(box.y + y, box.x + x) <= top + kAboveTopMm)
                        piece(y, x) = 255;
        }
        // It must still be a cap: a dome, and round enough.
        cv::Mat1i crop(box.size(), 0);
        crop.setTo(1, piece);
        const std::vector<CapMeasurement> m = measure_caps(crop, height(box), sub_raster(raster, box));
        if (m.empty() || m[0].height_mm - m[0].outline_height_mm < config.min_dome_mm ||
            m[0].feret_mm > config.max_elongation * m[0].visible_diameter_mm)
            continue;
        labels(box).setTo(next_label, piece);
        taken(box).setTo(255, piece);
        added.push_back(next_label++);
        ++reclaimed;
    }
    if (reclaimed == 0)
        return 0;
    // The new caps, and their neighbours, whose outlines now meet a cap
    // where they met casing.
    seg.labels = labels;
    remeasure(seg, added, taken, raster);
    seg.reclaimed += reclaimed;
    return reclaimed;
}

} // namespace capwatch::pipeline
