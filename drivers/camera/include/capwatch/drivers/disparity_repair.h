// Post-processing of a stereo disparity map of the bed, after SGBM. Pure
// image processing, in the left image's pixels; NaN marks no disparity.
#pragma once

#include <opencv2/core.hpp>

namespace capwatch::drivers {

// A specular highlight on a convex cap is the mirror image of the panel,
// which stereo places behind the cap (by about half its radius of
// curvature): the cap's top reads as a crater several mm deep. A cap has no
// crater. Where the disparity has a pit narrower than `radius_px` that lies
// on the image's bright class (Otsu: caps, not casing) and is brighter than
// its surroundings (the highlight), it is refilled with a dome fitted to the
// cap around it. Only raises, and by at most `max_raise_px`. Returns the
// pixels raised.
struct SpecularPitOptions {
    int radius_px = 14;
    double min_depth_px = 0.15;   // below the closing of the disparity
    double min_highlight_dn = 5;  // above the opening of the image
    int guard_px = 1;             // around a pit, not fitted: a crater's shallow edge
    int ring_px = 3;              // of the cap beyond that, fitted
    double same_cap_px = 1.5;     // a ring pixel this far from the pit's rim level is not on its cap
    double max_raise_px = 3.0;
};
long fill_specular_pits(cv::Mat1f& disparity, const cv::Mat1b& gray, const SpecularPitOptions& options = {});

// A median over the pixels `step` apart within `radius` of each pixel (a
// sparse window: the footprint of a wide one at the cost of a narrow one),
// weighted by likeness in the guide image, exp(-(dI)^2 / (2 sigma^2)), so a
// casing pixel beside a cap takes its value from the casing and a cap's rim
// from the cap. NaN pixels neither give nor get a value. OpenCV's ximgproc
// has a weighted median, but it quantises float input to 256 levels (0.2 px
// over a bed's disparities); this one returns input values exactly.
cv::Mat1f guided_weighted_median(const cv::Mat1f& disparity, const cv::Mat1b& guide, int radius, int step,
                                 double sigma_dn);

} // namespace capwatch::drivers
