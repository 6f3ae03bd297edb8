#pragma once
// Scoring scan exports against ground truth (`capwatch eval`).
//
// Predicted labels are resampled onto the ground-truth raster through both
// rasters (nearest pixel centre), so an export at any resolution is scored
// on the truth's grid. Instances are matched one-to-one by mask IoU, greedily
// from the highest IoU (at a threshold of 0.5 or more a match is unique
// anyway). Caps whose visible area is under `ignore_area_mm2` are neither
// misses nor, when something is found on them, false positives.

#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/scan_export.h"

#include <opencv2/core.hpp>

#include <array>
#include <filesystem>
#include <string>
#include <utility>
#include <vector>

namespace capwatch::app {

struct MatchCounts {
    long tp = 0, fp = 0, fn = 0;
    double precision() const { return tp + fp ? double(tp) / double(tp + fp) : 1.0; }
    double recall() const { return tp + fn ? double(tp) / double(tp + fn) : 1.0; }
    double f1() const {
        const double p = precision(), r = recall();
        return p + r > 0 ? 2 * p * r / (p + r) : 0.0;
    }
    void add(const MatchCounts& o) {
        tp += o.tp;
        fp += o.fp;
        fn += o.fn;
    }
};

// Where a matched cap's centre was exported relative to the truth: the
// truth's position, and the export's minus the truth's (dx > 0: exported
// too far along +x).
struct CentreError {
    double x_mm = 0, y_mm = 0;
    double dx_mm = 0, dy_mm = 0;
};

// The bed's extent (the truth's raster) cut in 3 x 3, and the centre errors
// of the caps whose truth lies in each cell: a stitcher that squeezes or
// shears the mosaic shows as opposite signs on opposite sides.
struct RegionCell {
    double x0_mm = 0, x1_mm = 0, y0_mm = 0, y1_mm = 0;
    long caps = 0;
    double mean_dx_mm = 0, mean_dy_mm = 0; // signed bias
    double mae_mm = 0;                     // mean distance
};
struct RegionGrid {
    std::array<RegionCell, 9> cells; // row-major: row 0 at the lowest y, column 0 at the lowest x
    double worst_mae_mm() const;     // over the cells holding caps
};
RegionGrid region_grid(const std::vector<CentreError>& errors, double x0_mm, double x1_mm, double y0_mm,
                       double y1_mm);

struct ScanScore {
    std::string scan_id;
    long gt_caps = 0;        // caps visible in the truth
    long ignored_caps = 0;   // of those, under the visible-area floor
    long predicted = 0;      // instances in the export
    MatchCounts at50, at70;  // detection at IoU >= 0.5 and >= 0.7
    MatchCounts pixels;      // cap pixels over the bed region (the paper's Sec. 2.5.2)
    // Matched caps at IoU >= 0.5, truth minus prediction.
    std::vector<double> diameter_error_mm, height_error_mm, centroid_error_mm;
    std::vector<CentreError> centre_errors;   // the same caps, signed
    double bed_x0_mm = 0, bed_x1_mm = 0, bed_y0_mm = 0, bed_y1_mm = 0; // the truth raster's extent
    std::vector<std::pair<int, int>> matches; // (truth id, export id) at IoU >= 0.5
    std::vector<int> false_positive_ids;      // export ids matched to nothing at 0.5
    std::vector<int> missed_ids;              // truth ids not found at 0.5
    std::vector<int> counted_truth_ids;       // truth caps visible and over the area floor
    std::vector<int> truth_harvested_ids;     // picked since the previous scan (gt.yaml)
    std::vector<int> export_harvested_ids;    // what the export says it saw picked
};

// Identity figures over a sequence of scans (in order), from the per-scan
// matches at IoU >= 0.5.
struct TrackingFigures {
    long truth_tracks = 0;      // mushrooms counted in at least one scan
    long consistent_tracks = 0; // one export id through every scan it is counted in, no gap, not shared
    long id_switches = 0;       // changes of export id along a mushroom's matches
    double idf1 = 0;            // identity F1 (Ristani et al. 2016) over all scans
    long harvests = 0;          // picked caps that were matched the scan before
    long harvests_detected = 0; //   ... whose export id was reported harvested in the scan they went
    double consistency() const { return truth_tracks ? double(consistent_tracks) / double(truth_tracks) : 1.0; }
    double harvest_recall() const { return harvests ? double(harvests_detected) / double(harvests) : 1.0; }
};

// `labels` of the export resampled onto the truth's raster (CV_16U, truth size).
cv::Mat resample_labels(const cv::Mat& labels, const storage::RasterInfo& from, const storage::RasterInfo& to,
                        cv::Size to_size);

ScanScore score_scan(const storage::GroundTruth& truth, const storage::ScanExport& prediction,
                     double ignore_area_mm2 = 80.0);

struct EvalSummary {
    std::vector<ScanScore> scans;
    MatchCounts at50, at70, pixels;
    long gt_caps = 0, ignored_caps = 0, predicted = 0;
    std::vector<double> diameter_error_mm, height_error_mm, centroid_error_mm;
    std::vector<CentreError> centre_errors;
    double bed_x0_mm = 0, bed_x1_mm = 0, bed_y0_mm = 0, bed_y1_mm = 0; // union over the scans
    void add(ScanScore score);
    RegionGrid regions() const { return region_grid(centre_errors, bed_x0_mm, bed_x1_mm, bed_y0_mm, bed_y1_mm); }
    static double mae(const std::vector<double>& errors);
    TrackingFigures tracking() const;
};

// Scores every export under `exports` against `capture_set`'s truth (the
// scans in export order). `tracked` says whether the exports carry track
// ids: `capwatch segment` numbers each scan's caps afresh, 1 to N (and its
// scan.json has a "track" timing too, the contract's), while a tracker
// gives new caps new ids and retires picked ones. Throws FormatError when
// there are no exports or a scan has no truth.
EvalSummary evaluate_exports(const std::filesystem::path& capture_set, const std::filesystem::path& exports,
                             double ignore_area_mm2, bool& tracked);

} // namespace capwatch::app
