#pragma once
// Camera and bed geometry shared by every pipeline stage.
//
// Bed coordinates are millimetres on the compost plane (capture-format.md):
// the origin lies straight below the optical centre with the rail at 0 mm,
// +x is the image's +x, +y is the rail's direction of travel (image +y).
// The rectified left image is a pinhole looking straight down from
// `height_mm` above the casing:
//
//     u = cx + fx * (x - cam_x) / Z        Z = height_mm - h
//     v = cy + fy * (y - cam_y) / Z
//
// for a surface point (x, y) at height h above the casing.

#include <opencv2/core.hpp>

namespace capwatch::pipeline {

struct PinholeCamera {
    int width = 1280;
    int height = 720;
    double fx = 693.0; // px
    double fy = 693.0; // px
    double cx = 639.5; // px
    double cy = 359.5; // px
    double depth_unit_mm = 0.1;   // depth image value * unit = Z in mm
    double height_mm = 749.0;     // optical centre above the casing

    // What the stitcher's rig solve finds (stitch.h); as reported, the rig
    // looks straight down and its depth is true. `tilt` turns a bed offset
    // from the optical centre (dx, dy, height_mm - h) into the tilted
    // camera's coordinates, whose third is the depth; reported depth is
    // `depth_scale` times the true depth.
    cv::Matx33d tilt = cv::Matx33d::eye();
    double depth_scale = 1.0;

    // Bed millimetres per image pixel at the casing plane.
    double mm_per_px_x() const { return height_mm / fx; }
    double mm_per_px_y() const { return height_mm / fy; }
    // Straight down with true depth: the fast nadir formulas hold.
    bool as_reported() const { return tilt == cv::Matx33d::eye() && depth_scale == 1.0; }
    // Pixel of the bed point (dx, dy) from the optical centre at height h,
    // and its depth along the optical axis (true mm); false behind the camera.
    bool project(double dx, double dy, double h, double& u, double& v, double& z) const;
};

// The tilt of a rig rolled about the rail's axis (bed y), then pitched about
// bed x, then yawed about its optical axis, in degrees (camera from nadir).
cv::Matx33d rig_tilt(double roll_deg, double pitch_deg, double yaw_deg = 0.0);

// Maps raster pixels to bed coordinates: pixel (u, v) covers
// x = x0_mm + (u + 0.5) * mm_per_px_x, y = y0_mm + (v + 0.5) * mm_per_px_y.
struct Raster {
    double x0_mm = 0.0;
    double y0_mm = 0.0;
    double mm_per_px_x = 1.0;
    double mm_per_px_y = 1.0;
    int width = 0;
    int height = 0;

    double x_of(double u) const { return x0_mm + (u + 0.5) * mm_per_px_x; }
    double y_of(double v) const { return y0_mm + (v + 0.5) * mm_per_px_y; }
    double u_of(double x_mm) const { return (x_mm - x0_mm) / mm_per_px_x - 0.5; }
    double v_of(double y_mm) const { return (y_mm - y0_mm) / mm_per_px_y - 0.5; }
};

// Region of interest in bed coordinates, mm.
struct BedRegion {
    double x_min_mm = -290.0;
    double x_max_mm = 290.0;
    double y_min_mm = -150.0;
    double y_max_mm = 1050.0;
};

// The raster that covers `region` at `mm_per_px` (whole pixels, origin at the
// region's corner).
Raster raster_for_region(const BedRegion& region, double mm_per_px);

} // namespace capwatch::pipeline
