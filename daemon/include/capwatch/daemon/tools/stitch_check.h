#pragma once
// Stitching accuracy against the simulator's truth: the figures of the
// foundation issue (offsets, cap-top positions, surface heights).

#include "capwatch/daemon/common/sim_scan.h"
#include "capwatch/pipeline/stitch.h"

#include <vector>

namespace capwatch::app {

struct StitchAccuracy {
    std::vector<double> pair_error_px;        // |measured - true offset|, px at the casing plane
    std::vector<double> cap_centre_error_mm;  // GT centre to where the mosaic shows the cap (its dome's fit)
    std::vector<cv::Point2d> cap_centre_offset_mm; // the same, signed (mosaic - truth)
    long cap_pixels = 0, cap_pixels_ok = 0;   // cap pixels 2 mm inside the rim, height within 3 mm
    long casing_pixels = 0, casing_pixels_ok = 0;
    long cap_pixels_unknown = 0, casing_pixels_unknown = 0; // no height in the mosaic
    // Casing 2 mm or more outside every cap rim: the band next to a rim is
    // where a one-pixel boundary error flips casing to a cap edge's height.
    long casing_clear_pixels = 0, casing_clear_pixels_ok = 0;
    // ... of those, how many the mosaic shows as bright as a cap (a ghost of
    // a cap painted onto the casing it hides).
    long casing_dark_pixels = 0, casing_clear_bright = 0; // dark-peat casing, and those shown bright

    double share_pairs_within(double px) const;
    double share_caps_within(double mm) const;
    double cap_height_share() const { return cap_pixels ? double(cap_pixels_ok) / cap_pixels : 0.0; }
    double casing_height_share() const { return casing_pixels ? double(casing_pixels_ok) / casing_pixels : 0.0; }
    double casing_bright_share() const {
        return casing_dark_pixels ? double(casing_clear_bright) / casing_dark_pixels : 0.0;
    }
    double casing_clear_height_share() const {
        return casing_clear_pixels ? double(casing_clear_pixels_ok) / casing_clear_pixels : 0.0;
    }
    void add(const StitchAccuracy& other);
};

StitchAccuracy check_stitch(const sim::BedModel& model, const SimulatedScan& scan, const pipeline::Mosaic& mosaic,
                            const pipeline::PinholeCamera& camera);

} // namespace capwatch::app
