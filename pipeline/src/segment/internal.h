#pragma once
// What the segmentation's stage files share and nothing outside them needs:
// constants, the priority flood, label bookkeeping, the incremental
// re-measure and the two methods' bodies. Not installed; include only from
// pipeline/src/segment/.

#include "capwatch/pipeline/segment.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>
#include <numeric>
#include <vector>

namespace capwatch::pipeline::detail {

inline constexpr double kPi = 3.14159265358979323846;
// Measured on the simulated bed: 1 and 2 mm/px meet the targets, 3 mm/px
// loses 5 % of the caps, 4 mm/px merges rims and small caps.
inline constexpr double kFinestNeededMmPerPx = 2.0;

inline int odd_at_least_3(double px) { return std::max(3, 2 * static_cast<int>(std::lround(0.5 * px)) + 1); }

inline double median_of(std::vector<float>& v) {
    if (v.empty())
        return 0.0;
    const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::nth_element(v.begin(), mid, v.end());
    return *mid;
}

// A cap's height from its pixels' heights: a robust top percentile, not
// the noisiest pixel. `v` is reordered; empty gives 0.
inline double cap_top_of(std::vector<float>& v) {
    if (v.empty())
        return 0.0;
    const auto top = v.begin() + static_cast<std::ptrdiff_t>(0.97 * static_cast<double>(v.size() - 1));
    std::nth_element(v.begin(), top, v.end());
    return *top;
}

// Height over diameter, the paper's maturity cue: after either changes.
inline double flatness_of(const CapMeasurement& m) { return m.diameter_mm > 0 ? m.height_mm / m.diameter_mm : 0.0; }

// --- priority flood ----------------------------------------------------------
//
// Hand-written: cv::watershed takes 8-bit 3-channel images only, leaves -1
// lines between basins and floods everything. These floods need float
// priorities, growth limited to a mask (and, in overlap resolution, to the
// pixels an instance claims), every pixel assigned, and the level at which
// two basins meet. A bucket queue over quantised priorities keeps it O(n).
class PriorityFlood {
public:
    PriorityFlood(const cv::Mat1f& cost, float step) : m_cost(cost), m_per_level(1.0f / step) {
        double lo = 0, hi = 0;
        cv::minMaxLoc(cost, &lo, &hi);
        m_min = static_cast<float>(lo);
        const double levels = std::ceil((hi - lo) / step) + 1.0;
        m_buckets.resize(static_cast<size_t>(std::clamp(levels, 1.0, 65536.0)));
    }

    // `labels` CV_32S: >0 seeds, 0 free. can_grow(index, label) says whether a
    // free pixel may take the label; on_contact(p, q, label_p, label_q) is
    // called when a growing basin touches another.
    template <class CanGrow, class OnContact>
    void run(cv::Mat1i& labels, CanGrow&& can_grow, OnContact&& on_contact) {
        const int w = labels.cols, h = labels.rows;
        int* lab = labels.ptr<int>(0);
        for (int i = 0, n = w * h; i < n; ++i)
            if (lab[i] > 0)
                push(i, 0);
        for (size_t level = 0; level < m_buckets.size(); ++level) {
            auto& bucket = m_buckets[level];
            for (size_t k = 0; k < bucket.size(); ++k) {
                const int p = bucket[k];
                const int l = lab[p];
                const int x = p % w, y = p / w;
                const int nbr[4] = {x > 0 ? p - 1 : -1, x + 1 < w ? p + 1 : -1, y > 0 ? p - w : -1,
                                    y + 1 < h ? p + w : -1};
                for (const int q : nbr) {
                    if (q < 0)
                        continue;
                    if (lab[q] == 0) {
                        if (can_grow(q, l)) {
                            lab[q] = l;
                            push(q, level);
                        }
                    } else if (lab[q] != l) {
                        on_contact(p, q, l, lab[q]);
                    }
                }
            }
            bucket.clear();
            bucket.shrink_to_fit();
        }
    }

private:
    void push(int index, size_t at_least) {
        const float c = m_cost.ptr<float>(0)[index];
        auto level = static_cast<size_t>(std::max(0.0f, (c - m_min) * m_per_level));
        level = std::min(std::max(level, at_least), m_buckets.size() - 1);
        m_buckets[level].push_back(index);
    }

    const cv::Mat1f& m_cost;
    float m_per_level;
    float m_min = 0;
    std::vector<std::vector<int>> m_buckets;
};

struct UnionFind {
    std::vector<int> parent;
    explicit UnionFind(int n) : parent(static_cast<size_t>(n)) { std::iota(parent.begin(), parent.end(), 0); }
    int find(int a) {
        while (parent[static_cast<size_t>(a)] != a)
            a = parent[static_cast<size_t>(a)] = parent[static_cast<size_t>(parent[static_cast<size_t>(a)])];
        return a;
    }
};

// Renumbers labels (through `map_in` when given: label -> new value, <= 0
// drops it) to 1..N, keeping their order; returns N.
int compact_labels(cv::Mat1i& labels, const std::vector<int>& map_in = {});

struct LabelBoxes {
    std::vector<cv::Rect> box;   // index = label
    std::vector<int> area;
};

LabelBoxes label_boxes(const cv::Mat1i& labels, int count);

// The highest label of a CV_32S label image (0 when it has none).
int max_label(const cv::Mat1i& labels);

// Area over convex hull of the 255 pixels of `mask`, which must be one
// piece clear of the border (0 otherwise): a disc of pixels is ~0.975, two
// touching caps leave a waist.
double solidity_of(const cv::Mat1b& mask);

// The smallest cap's area, in pixels of `raster`.
int min_cap_px(const Raster& raster, const SegmentConfig& config);

// The part `box` of `raster`, as a raster of its own.
Raster sub_raster(const Raster& raster, const cv::Rect& box);

// Per label: keep the largest 8-connected piece, fill its holes, drop it if
// under `min_px`. Returns the surviving count after compaction.
int clean_labels(cv::Mat1i& labels, int min_px);

void check_inputs(const cv::Mat& rgb, const cv::Mat& height);

// Measures `changed` labels of seg.labels (1..max) again, and every cap
// whose pixels touch `touched` (CV_8U, may be empty): those caps' outlines
// changed between casing and cap. New labels (above seg.caps.size()) are
// appended in order. The result equals measure_caps() of the whole image.
void remeasure(Segmentation& seg, const std::vector<int>& changed, const cv::Mat1b& touched, const Raster& raster);

// The paper's RD-GuideNet (paper.cpp) and capwatch's height-ordered flood
// with its validation (flood.cpp), from the preprocessed mosaic to labels.
cv::Mat segment_rd_guidenet(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                            const StageHook& hook, Segmentation& out);
cv::Mat segment_watershed(const Preprocessed& pre, const Raster& raster, double mm_per_px,
                          const SegmentConfig& config, const StageHook& hook, Segmentation& out);

} // namespace capwatch::pipeline::detail
