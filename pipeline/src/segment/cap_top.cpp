// Cap tops on a smoothed surface: measure_cap_tops in segment.h.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <cmath>
#include <vector>

namespace capwatch::pipeline {
using namespace detail;

int measure_cap_tops(Segmentation& seg, const cv::Mat& filled, const Raster& raster, const SegmentConfig& config) {
    if (!(config.cap_top_smooth_mm > 0) || seg.height.empty() || seg.labels.empty())
        return 0;
    const cv::Mat1i labels = seg.labels;
    const cv::Mat1f& height = seg.height;
    // The measured heights only, averaged over a box by normalised
    // convolution: what was filled in from neighbours, or is unknown, has
    // no weight.
    cv::Mat1f value(height.size(), 0.0f), weight(height.size(), 0.0f);
    const cv::Mat1b was_filled = filled.empty() ? cv::Mat1b() : cv::Mat1b(filled);
    for (int y = 0; y < height.rows; ++y)
        for (int x = 0; x < height.cols; ++x) {
            const float h = height(y, x);
            if (std::isfinite(h) && (was_filled.empty() || !was_filled(y, x)) && labels(y, x) > 0) {
                value(y, x) = h;
                weight(y, x) = 1.0f;
            }
        }
    const int box = odd_at_least_3(config.cap_top_smooth_mm / (0.5 * (raster.mm_per_px_x + raster.mm_per_px_y)));
    cv::blur(value, value, {box, box}, {-1, -1}, cv::BORDER_CONSTANT);
    cv::blur(weight, weight, {box, box}, {-1, -1}, cv::BORDER_CONSTANT);

    const int count = static_cast<int>(seg.caps.size());
    const LabelBoxes boxes = label_boxes(labels, count);
    std::vector<float> smoothed;
    int measured = 0;
    for (CapMeasurement& m : seg.caps) {
        const cv::Rect& b = boxes.box[static_cast<size_t>(m.label)];
        if (b.empty())
            continue;
        smoothed.clear();
        for (int y = b.y; y < b.br().y; ++y)
            for (int x = b.x; x < b.br().x; ++x)
                // Most of the box on measured cap pixels: not the rim, where
                // the box reaches over the casing.
                if (labels(y, x) == m.label && weight(y, x) > 0.75f)
                    smoothed.push_back(value(y, x) / weight(y, x));
        if (smoothed.size() < 12)
            continue;
        m.height_mm = cap_top_of(smoothed);
        m.flatness = flatness_of(m);
        ++measured;
    }
    return measured;
}

} // namespace capwatch::pipeline
