// Instances on missing depth: dropped (drop_unmeasured in segment.h).
#include "internal.h"

#include <cmath>
#include <vector>

namespace capwatch::pipeline {
using namespace detail;

int drop_unmeasured(Segmentation& seg, const cv::Mat& height_mm, const cv::Mat& filled, const SegmentConfig& config) {
    if (seg.labels.empty() || seg.caps.empty())
        return 0;
    CV_Assert(height_mm.type() == CV_32FC1 && height_mm.size() == seg.labels.size());
    CV_Assert(filled.empty() || (filled.type() == CV_8UC1 && filled.size() == seg.labels.size()));
    cv::Mat1i labels = seg.labels;
    const size_t count = seg.caps.size();
    std::vector<long> cells(count + 1, 0), unmeasured(count + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* l = labels.ptr<int>(y);
        const float* h = height_mm.ptr<float>(y);
        const uint8_t* f = filled.empty() ? nullptr : filled.ptr<uint8_t>(y);
        for (int x = 0; x < labels.cols; ++x) {
            if (l[x] <= 0 || static_cast<size_t>(l[x]) > count)
                continue;
            ++cells[static_cast<size_t>(l[x])];
            unmeasured[static_cast<size_t>(l[x])] += std::isnan(h[x]) || (f && f[x]);
        }
    }
    std::vector<int> keep(count + 1, 0);
    std::vector<CapMeasurement> kept;
    int removed = 0;
    for (size_t k = 1; k <= count; ++k) {
        const bool measured = cells[k] > 0 && static_cast<double>(unmeasured[k]) <=
                                                   config.max_unmeasured_share * static_cast<double>(cells[k]);
        if (measured) {
            keep[k] = static_cast<int>(k);
            kept.push_back(seg.caps[k - 1]);
            kept.back().label = static_cast<int>(kept.size());
        } else {
            ++removed;
        }
    }
    if (removed == 0)
        return 0;
    compact_labels(labels, keep); // keeps the order, so kept[i] is label i + 1
    seg.labels = labels;
    seg.caps = std::move(kept);
    // Counted, not warned: a real bed's holes make such instances every
    // scan, and a warning would mark every scan partial.
    seg.unmeasured += removed;
    return removed;
}

} // namespace capwatch::pipeline
