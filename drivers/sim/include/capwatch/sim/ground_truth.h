#pragma once
// Ground truth of a bed state seen straight from above, on a raster.

#include "capwatch/sim/bed_model.h"

#include <opencv2/core.hpp>

namespace capwatch::sim {

struct TopRaster {
    double x0_mm = 0, y0_mm = 0, mm_per_px = 1.0;
    int width = 0, height = 0;
};

struct TopView {
    cv::Mat1f height_mm; // true surface height above the casing
    cv::Mat labels;      // CV_16UC1: id of the cap whose top is highest there, 0 = none
};

TopView render_top_view(const BedModel& model, const BedState& state, const TopRaster& raster);

} // namespace capwatch::sim
