// Caps' far sides, which the stereo depth misses: refit_far_sides in segment.h.
#include "internal.h"

#include <algorithm>
#include <cmath>

namespace capwatch::pipeline {
using namespace detail;

int refit_far_sides(Segmentation& seg, const ViewGeometry& view, const SegmentConfig& config) {
    if (!(config.far_side_loss_share > 0) || view.camera_mm.empty() || !(view.camera_height_mm > 0))
        return 0;
    int moved = 0;
    for (CapMeasurement& m : seg.caps) {
        const double distance_mm = view.camera_height_mm - m.height_mm;
        if (m.area_px <= 0 || !(distance_mm > 0) || !(m.height_mm > 0))
            continue;
        // Across the bed every frame sees a cap from the same side; the
        // frame nearest along the rail stands for them all.
        const auto nearest = std::min_element(view.camera_mm.begin(), view.camera_mm.end(),
                                              [&](const cv::Point2d& a, const cv::Point2d& b) {
                                                  return std::abs(a.y - m.y_mm) < std::abs(b.y - m.y_mm);
                                              });
        // The reference camera looks outward across the cap's +x side, the
        // second one (baseline along +x) across its -x side, each where it
        // stands on the other side of that edge.
        const double r = 0.5 * m.diameter_mm;
        const double left_cam_x = nearest->x, right_cam_x = nearest->x + view.stereo_baseline_mm;
        const double tan_minus_x = std::max(0.0, (std::max(left_cam_x, right_cam_x) - (m.x_mm - r)) / distance_mm);
        const double tan_plus_x = std::max(0.0, ((m.x_mm + r) - std::min(left_cam_x, right_cam_x)) / distance_mm);
        const double loss_minus_x = config.far_side_loss_share * m.height_mm * tan_minus_x;
        const double loss_plus_x = config.far_side_loss_share * m.height_mm * tan_plus_x;
        if (loss_minus_x <= 0 && loss_plus_x <= 0)
            continue;
        m.x_mm -= 0.5 * (loss_minus_x - loss_plus_x);
        m.diameter_mm += 2.0 / kPi * (loss_minus_x + loss_plus_x);
        m.flatness = flatness_of(m);
        ++moved;
    }
    return moved;
}

} // namespace capwatch::pipeline
