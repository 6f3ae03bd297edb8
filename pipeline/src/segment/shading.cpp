// The light's pull on outlines along the rail: correct_shading in segment.h.
#include "internal.h"

#include <cmath>
#include <cstdio>
#include <vector>

namespace capwatch::pipeline {
using namespace detail;

namespace {
// How far past a cap's outline, along the rail, its depth's edge is looked
// for, and no other cap may stand. The depth's edge lies within a
// millimetre or two of the outline; 5 mm takes in its noise filter's blur.
constexpr double kShadingMarginMm = 5.0;
} // namespace

ShadingShift correct_shading(Segmentation& seg, const cv::Mat& height_mm, const cv::Mat& filled, const Raster& raster,
                             const SegmentConfig& config) {
    ShadingShift shift;
    if (!(config.shading_max_shift_mm > 0) || seg.height.empty() || seg.labels.empty() || !(raster.mm_per_px_y > 0))
        return shift;
    const cv::Mat1i labels = seg.labels;
    const cv::Mat1f& height = seg.height;
    const cv::Mat1f raw = height_mm.empty() ? cv::Mat1f() : cv::Mat1f(height_mm);
    const cv::Mat1b was_filled = filled.empty() ? cv::Mat1b() : cv::Mat1b(filled);
    const int pad = std::max(2, static_cast<int>(std::lround(kShadingMarginMm / raster.mm_per_px_y)));
    const LabelBoxes boxes = label_boxes(labels, static_cast<int>(seg.caps.size()));
    const cv::Rect all(0, 0, labels.cols, labels.rows);

    std::vector<float> offsets;
    for (const CapMeasurement& m : seg.caps) {
        const cv::Rect& b = boxes.box[static_cast<size_t>(m.label)];
        if (b.empty() || m.area_mm2 < config.shading_min_cap_area_mm2)
            continue;
        const cv::Rect around(b.x, b.y - pad, b.width, b.height + 2 * pad);
        if ((around & all) != around)
            continue; // cut by the mosaic's edge
        // Column by column through the cap's middle (where its outline
        // crosses the column steeply), where both ends face the casing: the
        // label's run against the run of depth above half the outline's
        // height through the same middle pixel. Each run's two ends must lie
        // on measured depth, or the column says nothing (a highlight's
        // hole, a far flank).
        const double level = std::max(config.min_cap_edge_mm, 0.5 * m.outline_height_mm);
        auto measured = [&](int x, int y) {
            return around.contains({x, y}) && (raw.empty() || std::isfinite(raw(y, x))) &&
                   (was_filled.empty() || !was_filled(y, x));
        };
        double sum = 0;
        int columns = 0;
        const int x_from = b.x + b.width / 5, x_to = b.br().x - b.width / 5;
        for (int x = x_from; x < x_to; ++x) {
            int top = -1, bottom = -1;
            for (int y = b.y; y < b.br().y; ++y)
                if (labels(y, x) == m.label) {
                    if (top < 0)
                        top = y;
                    bottom = y;
                }
            if (top < 0)
                continue;
            // Casing beyond both ends: a neighbour's depth would join this cap's.
            bool free_ends = true;
            for (int k = 1; k <= pad && free_ends; ++k)
                free_ends = labels(top - k, x) == 0 && labels(bottom + k, x) == 0;
            if (!free_ends)
                continue;
            const int middle = (top + bottom) / 2;
            if (!measured(x, middle) || height(middle, x) < level)
                continue;
            int depth_top = middle, depth_bottom = middle;
            while (measured(x, depth_top - 1) && height(depth_top - 1, x) >= level)
                --depth_top;
            while (measured(x, depth_bottom + 1) && height(depth_bottom + 1, x) >= level)
                ++depth_bottom;
            // Each run of depth must end on a measured pixel below the level.
            if (!measured(x, depth_top - 1) || !measured(x, depth_bottom + 1))
                continue;
            // Where the depth crosses the level, between pixel centres; the
            // label's edges are the pixels' own edges, half a pixel out.
            const auto crossing = [&](int inside, int outside) {
                const double hi = height(inside, x), lo = height(outside, x);
                return inside + (outside - inside) * (hi - level) / std::max(1e-6, hi - lo);
            };
            const double depth_middle = 0.5 * (crossing(depth_top, depth_top - 1) + crossing(depth_bottom, depth_bottom + 1));
            sum += depth_middle - 0.5 * (top + bottom);
            ++columns;
        }
        if (columns < 5)
            continue;
        offsets.push_back(static_cast<float>(sum / columns * raster.mm_per_px_y));
    }
    shift.caps = static_cast<int>(offsets.size());
    if (shift.caps < config.shading_min_caps)
        return shift;
    shift.y_mm = median_of(offsets);
    if (std::abs(shift.y_mm) > config.shading_max_shift_mm) {
        char text[160];
        std::snprintf(text, sizeof text,
                      "outlines sit %.2f mm along the rail from the depth's on %d caps, over the %.2f mm a "
                      "light can explain: not corrected",
                      shift.y_mm, shift.caps, config.shading_max_shift_mm);
        seg.warnings.push_back(text);
        return shift;
    }
    for (CapMeasurement& m : seg.caps)
        m.y_mm += shift.y_mm;
    shift.applied = true;
    return shift;
}

} // namespace capwatch::pipeline
