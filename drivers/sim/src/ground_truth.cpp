#include "capwatch/sim/ground_truth.h"

#include <algorithm>
#include <cmath>

namespace capwatch::sim {

TopView render_top_view(const BedModel& model, const BedState& state, const TopRaster& r) {
    TopView tv;
    tv.height_mm.create(r.height, r.width);
    tv.labels = cv::Mat(r.height, r.width, CV_16UC1, cv::Scalar(0));
    for (int row = 0; row < r.height; ++row)
        for (int col = 0; col < r.width; ++col)
            tv.height_mm(row, col) = static_cast<float>(
                model.ground_height(r.x0_mm + (col + 0.5) * r.mm_per_px, r.y0_mm + (row + 0.5) * r.mm_per_px));
    for (const CapState& cap : state.caps) {
        const double reach = cap.radius_mm() * (1.0 + cap.elongation) + r.mm_per_px;
        const int c0 = std::max(0, static_cast<int>(std::floor((cap.x_mm - reach - r.x0_mm) / r.mm_per_px)));
        const int c1 = std::min(r.width - 1, static_cast<int>(std::ceil((cap.x_mm + reach - r.x0_mm) / r.mm_per_px)));
        const int r0 = std::max(0, static_cast<int>(std::floor((cap.y_mm - reach - r.y0_mm) / r.mm_per_px)));
        const int r1 = std::min(r.height - 1, static_cast<int>(std::ceil((cap.y_mm + reach - r.y0_mm) / r.mm_per_px)));
        for (int row = r0; row <= r1; ++row)
            for (int col = c0; col <= c1; ++col) {
                const double h = cap.height_at(r.x0_mm + (col + 0.5) * r.mm_per_px, r.y0_mm + (row + 0.5) * r.mm_per_px);
                if (h >= 0.0 && h > tv.height_mm(row, col)) {
                    tv.height_mm(row, col) = static_cast<float>(h);
                    tv.labels.at<uint16_t>(row, col) = static_cast<uint16_t>(cap.id);
                }
            }
    }
    return tv;
}

} // namespace capwatch::sim
