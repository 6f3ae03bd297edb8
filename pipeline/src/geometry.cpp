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

} // namespace capwatch::pipeline
