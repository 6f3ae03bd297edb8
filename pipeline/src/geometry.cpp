#include "capwatch/pipeline/geometry.h"

#include <cmath>

namespace capwatch::pipeline {

Raster raster_for_region(const BedRegion& region, double mm_per_px) {
    Raster r;
    r.x0_mm = region.x_min_mm;
    r.y0_mm = region.y_min_mm;
    r.mm_per_px_x = mm_per_px;
    r.mm_per_px_y = mm_per_px;
    r.width = std::max(0, static_cast<int>(std::ceil((region.x_max_mm - region.x_min_mm) / mm_per_px - 1e-9)));
    r.height = std::max(0, static_cast<int>(std::ceil((region.y_max_mm - region.y_min_mm) / mm_per_px - 1e-9)));
    return r;
}

bool PinholeCamera::project(double dx, double dy, double h, double& u, double& v, double& z) const {
    const cv::Vec3d p = tilt * cv::Vec3d(dx, dy, height_mm - h);
    if (!(p[2] > 1.0))
        return false;
    u = cx + fx * p[0] / p[2];
    v = cy + fy * p[1] / p[2];
    z = p[2];
    return true;
}

cv::Matx33d rig_tilt(double roll_deg, double pitch_deg, double yaw_deg) {
    constexpr double kRad = 3.14159265358979323846 / 180.0;
    const double r = roll_deg * kRad, p = pitch_deg * kRad, w = yaw_deg * kRad;
    const cv::Matx33d roll(std::cos(r), 0, -std::sin(r), 0, 1, 0, std::sin(r), 0, std::cos(r));
    const cv::Matx33d pitch(1, 0, 0, 0, std::cos(p), -std::sin(p), 0, std::sin(p), std::cos(p));
    const cv::Matx33d yaw(std::cos(w), -std::sin(w), 0, std::sin(w), std::cos(w), 0, 0, 0, 1);
    return yaw * pitch * roll;
}

} // namespace capwatch::pipeline
