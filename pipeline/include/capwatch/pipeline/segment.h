#pragma once
// Segmenting mushroom caps in a bed mosaic, and measuring them.
//
// Two methods, chosen by SegmentConfig::method:
//
//  * RdGuideNet, the paper's depth-guided geometric method (Section 2.3):
//    Otsu foreground and background depth homogenisation (Sec. 2.3.1),
//    markers at depth peaks (Sec. 2.3.2), a radial depth-gradient boundary
//    search around each marker (Eq. 5, Fig. 7), three refinement passes and
//    convex-hull masks (Sec. 2.3.3), then overlap resolution by a marker
//    watershed (Sec. 2.4). Kept so its figures can be measured beside ours.
//
//  * Watershed (default): the same preprocessing, then a height-ordered
//    flood from every local maximum of the smoothed height, inside a
//    foreground that needs both cap colour and cap height; basins merge
//    unless their peak stands `min_dynamic_mm` above the saddle where they
//    meet (h-maxima by a merge tree), so touching caps part along the crease
//    between their domes and small or low caps keep a marker of their own.
//    Bin rims and the floor are recognised as structure, not growth, and
//    every instance must be a dome.
//
// Everything runs on the orthographic mosaic (bed raster, heights above the
// casing), so sizes in pixels times mm_per_px are true sizes. Parameters are
// millimetres and are converted with the raster once.
//
// Errors: a contract violation (sizes or pixel types that differ) throws
// std::invalid_argument; degenerate input (no depth, no caps, 1x1 px) is not
// an error: the result is empty or what could be found, with a warning.

#include "capwatch/pipeline/geometry.h"

#include <opencv2/core.hpp>

#include <functional>
#include <string>
#include <string_view>
#include <vector>

namespace capwatch::pipeline {

enum class SegmentMethod { Watershed, RdGuideNet };

struct SegmentConfig {
    SegmentMethod method = SegmentMethod::Watershed;

    // --- shared ---------------------------------------------------------
    double max_cap_diameter_mm = 70.0;   // largest cap expected (sizes the paper's patch)
    double min_cap_area_mm2 = 40.0;      // smaller instances are specks, removed
    double casing_band_mm = 25.0;        // background within this of the casing plane fits the plane;
                                         //   farther is floor or rim, not casing
    double speck_area_mm2 = 12.0;        // overlap resolution: fragments under this are dropped
    double max_unmeasured_share = 0.5;   // drop_unmeasured(): an instance more of whose cells than this
                                         //   have no measured height (unknown, or filled from neighbours)
                                         //   is not a cap: holes in the depth make edges of their own
    double far_side_loss_share = 0.106;  // refit_far_sides(): the band a cap's side loses, as a share
                                         //   of its height times the view's tangent across that side
                                         //   (0: no refit). Measured, not derived: the x errors of
                                         //   4204 caps, tuning seeds 101-103, fit 0.106 (0.111 on
                                         //   free caps, 0.101 in clusters)
    double shading_max_shift_mm = 1.5;   // correct_shading(): the largest shift it applies (0: off);
                                         //   more is no light's doing, and is reported, not applied
    double shading_min_cap_area_mm2 = 150.0; // ... the caps it measures the shift on: at least this big
    int shading_min_caps = 12;           //   ... and at least this many of them, or nothing is moved
    double cap_top_smooth_mm = 5.0;      // measure_cap_tops(): heights are averaged over this box before
                                         //   the top is taken (0: the raw 97th percentile stands)

    // --- RD-GuideNet (the paper's values converted at its 0.925 px/mm) ---
    double peak_window_mm = 5.4;         // Gaussian-weighted 5x5 px window ...
    double peak_stride_mm = 3.2;         //   ... moved with a 3 px stride
    double min_marker_separation_mm = 19.5; // 18 px: closer markers are one cap
    int boundary_directions = 36;        // rays from each marker
    double refine_deviation_mm = 10.8;   // pass (b): 10 px from the mean of 10 neighbours
    int refine_neighbours = 10;
    double boundary_rise_mm = 1.0;       // a ray stops once the height rises this much (a neighbour)
    double refine_sigma = 2.5;           // pass (c): radii beyond this many SDs are dropped

    // --- Watershed (ours) -------------------------------------------------
    double smooth_sigma_mm = 1.0;        // height smoothing before the flood
    double min_cap_edge_mm = 3.0;        // a cap's rim stands at least this above the casing
                                         //   (the youngest pins ~5 mm; casing clumps are brown)
    double cap_colour_share = 0.22;      // a cap pixel is brighter than the casing by this share of
                                         //   the casing-to-cap contrast (measured: 0.22 balances the
                                         //   outline's missed and extra pixels; Otsu cuts into the
                                         //   shaded sides and misses 16 % of cap pixels)
    double min_dynamic_mm = 2.2;         // a peak less than this above its saddle is not a cap
    double edge_distance_weight = 1.0;   // mm of flood surface per mm from the foreground's edge ...
    double edge_distance_cap_mm = 20.0;  //   ... counted up to this distance (15 left the flat tops of
                                         //   open caps to noise: split in up to four; 20 on seed 12: 4 -> 1 FP)
    double shape_dynamic_mm = 6.0;       // up to this dynamic, two basins whose union is one disc merge
    double merge_solidity = 0.94;        //   (area over convex hull: a disc of pixels ~0.975, two touching
                                         //   caps 0.92-0.955; on dense beds, seed 12, 0.96 left 22 caps
                                         //   split by depth noise, 0.94 four)
    double min_dome_mm = 1.5;            // an instance's top stands this far above its outline
    double split_min_dynamic_mm = 0.5;   // split_by_previous: each piece's top this far above where
                                         //   it meets the others (the previous scan vouches for
                                         //   the pieces, so less than min_dynamic_mm)
    double reclaim_grow_mm = 2.0;        // reclaim_previous: a re-claimed cap may grow this much
                                         //   past its previous outline (pins grow ~1 mm a scan)
    double max_hole_mm2 = 20.0;          // foreground holes up to this are filled (flecks, missing depth)
    double structure_run_mm = 100.0;     // level runs this long are rims or walls, not caps
    double structure_level_mm = 1.5;     //   ("level": height changes less than this per ~3 mm)
    double structure_reach_mm = 12.0;    // a rim extends at most this far from its level runs
    double max_elongation = 2.2;         // Feret over equivalent diameter beyond this: not a cap
};

// One cap, in bed coordinates.
// Sectors of a cap's compact outline: 16 radii, 22.5 degrees apart (enough
// for a picker to place its cup; 16 bytes an observation in the database).
inline constexpr int kOutlineSectors = 16;

struct CapMeasurement {
    int label = 0;                   // value in the label image
    int area_px = 0;                 // visible pixels
    double x_mm = 0, y_mm = 0;       // cap centre (the fitted outline's centre, hidden part included)
    double centroid_x_mm = 0, centroid_y_mm = 0; // centroid of the visible mask
    double diameter_mm = 0;          // equivalent-circle diameter of the whole cap (fitted outline)
    double visible_diameter_mm = 0;  // equivalent-circle diameter of the visible area
    double feret_mm = 0;             // maximum Feret diameter of the visible mask
    double height_mm = 0;            // cap top above the casing: 97th percentile of the mask's heights
    double outline_height_mm = 0;    // median height of the mask's outline (a dome's top stands above it)
    double area_mm2 = 0;             // visible area
    double circularity = 0;          // 4 pi A / P^2 of the visible mask, 1 for a disc
    double flatness = 0;             // height over diameter: falls as the cap opens (maturity cue)
    double hidden_share = 0;         // share of the outline that borders another cap
    // Compact outline of the visible mask, in bed mm around (x_mm, y_mm):
    // radius k is the farthest outline point in the sector centred on
    // angle (k + 0.5) * 360 / kOutlineSectors degrees, measured from +x
    // towards +y. Empty when the cap has no outline (never, for a kept cap).
    std::vector<float> outline_radius_mm;
};

struct Segmentation {
    cv::Mat labels;                     // CV_32SC1 on the mosaic raster: 0 casing/other, 1..N caps
    std::vector<CapMeasurement> caps;   // one per label, caps[i].label == i + 1
    std::vector<std::string> warnings;  // degenerate input, explained
    int markers = 0;                    // markers found before validation
    int rejected = 0;                   // instances rejected (structure, not dome-shaped, specks)
    int split_by_previous = 0;          // instances split by split_by_previous()
    int reclaimed = 0;                  // instances added by reclaim_previous()
    int unmeasured = 0;                 // instances removed by drop_unmeasured()
    cv::Mat1f height;                   // watershed: height above the casing the caps were measured on ...
    cv::Mat1f flood_height;             //   ... and the surface the flood ran on (for split_by_previous)
    cv::Mat1b foreground;               //   ... and its foreground (for reclaim_previous), 255 = cap pixel
};

// What correct_shading() measured and did.
struct ShadingShift {
    double y_mm = 0.0;   // the depth's edges' middle minus the label's, along the rail (median over caps)
    int caps = 0;        // caps it was measured on
    bool applied = false;
};

// Called at each stage boundary with the name of the stage just finished, so
// a caller (the bench, the daemon) can time stages without the pipeline
// reading a clock.
using StageHook = std::function<void(std::string_view stage)>;

// Segments the caps of a mosaic. `rgb` CV_8UC3, `height_mm` CV_32FC1 (NaN =
// unknown), both on `raster`.
Segmentation segment(const cv::Mat& rgb, const cv::Mat& height_mm, const Raster& raster,
                     const SegmentConfig& config, const StageHook& hook = {});

// --- stages, exposed for tests and benchmarks -----------------------------

struct Preprocessed {
    cv::Mat1b gray;          // luminance of the mosaic
    double casing_gray = 0;  // median luminance of the casing
    double cap_gray = 0;     // median luminance of what stands tall above it
    cv::Mat1b valid;         // 255 where the height is known
    cv::Mat1b otsu;          // 255 where the gray value is above Otsu's threshold (Sec. 2.3.1)
    double otsu_threshold = 0;
    cv::Mat1f height;        // height above the fitted casing plane; unknown and background
                             //   pixels hold 0 (the paper's homogenised background), so
                             //   neither can make a peak or a boundary
    cv::Vec3d casing_plane;  // casing height = a + b x_px + c y_px, mm, in the mosaic's heights
    int casing_samples = 0;  // background pixels the plane was fitted on
};

// Otsu foreground, casing plane, homogenised height (paper Sec. 2.3.1).
Preprocessed preprocess(const cv::Mat& rgb, const cv::Mat& height_mm, const SegmentConfig& config,
                        std::vector<std::string>* warnings = nullptr);

// Paper Sec. 2.3.2: Gaussian-weighted window response with stride, bilateral
// smoothing, connected high-elevation regions, their highest pixels, then the
// proximity filter. `height` as from preprocess(); `mm_per_px` of the raster.
std::vector<cv::Point> depth_peak_markers(const cv::Mat1f& height, const cv::Mat1b& foreground,
                                          double mm_per_px, const SegmentConfig& config);

// Paper Eq. 5: the mean outward gradient over the square ring B(r) of a
// min-max normalised patch, G(r) = mean_{p in B(r)} max(0, mean_{q in N8(p) n B(r+1)} D(p) - D(q)).
// `patch` CV_32F, centred on the marker; returns G(1..R) at index r.
std::vector<double> ring_gradient_profile(const cv::Mat1f& patch);

// One ray of the radial search (Fig. 7): the outward-descent peaks along a
// direction. Radii in px from the marker; 0 = none.
struct RayBoundary {
    double angle_rad = 0;
    double radius_px = 0;   // the steepest descent before the depth rises again (candidate)
    double backup_px = 0;   // the second-steepest (refinement pass (a))
};

// Paper Sec. 2.3.3: along each of `directions` rays from `marker`, the outward
// gradient of the normalised patch; the boundary is the steepest descent, the
// search stopping where the depth, having descended, rises `rise_mm` again
// (a touching neighbour).
std::vector<RayBoundary> radial_boundary(const cv::Mat1f& height, cv::Point marker, int radius_px, int directions,
                                         double rise_mm = 1.0);

// Refinement passes (b) and (c) of Sec. 2.3.3 on the rays of pass (a): a
// radius farther than `deviation_px` from the mean of its `neighbours`
// contour neighbours is replaced by its backup when that fits, else dropped;
// then points beyond `sigma` SDs of the mean radius about the centroid are
// dropped. Returns the surviving boundary points.
std::vector<cv::Point2f> refine_boundary(const std::vector<RayBoundary>& rays, cv::Point marker, double deviation_px,
                                         int neighbours, double sigma);

// An instance mask within its bounding box on the raster.
struct InstanceMask {
    cv::Rect box;
    cv::Mat1b mask; // box.size(), 255 inside
};

// Sec. 2.4: instance masks that may overlap become one
// label image. Pixels claimed once keep their label; pixels claimed by
// several go to the instance whose confident interior reaches them first in
// a watershed on the Sobel ridge map of `smoothed_height`, grown only inside
// the overlap; then holes are filled and fragments under `speck_px` dropped.
cv::Mat resolve_overlaps(const std::vector<InstanceMask>& masks, cv::Size size, const cv::Mat1f& smoothed_height, int speck_px);

// Foreground of our method: cap colour (Otsu) and cap height together, bin
// rims, walls and floor removed. 255 = cap pixel.
cv::Mat1b cap_foreground(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                         const StageHook& hook = {});

// Long level runs of tall surface along rows or columns: rims and walls.
cv::Mat1b structure_mask(const cv::Mat1f& height, double mm_per_px, const SegmentConfig& config);

// Height-ordered flood from the local maxima of `height` inside `mask`,
// merging basins whose dynamic is under `min_dynamic_mm`, and those under
// `shape_dynamic_mm` whose union is a disc (solidity `merge_solidity`).
// CV_32S labels 1..N.
cv::Mat flood_instances(const cv::Mat1f& height, const cv::Mat1b& mask, const SegmentConfig& config,
                        int* markers = nullptr);

// Measurements of every label 1..max of `labels` (CV_32S); `height` as from
// preprocess(). Labels with no pixels get area 0.
std::vector<CapMeasurement> measure_caps(const cv::Mat& labels, const cv::Mat1f& height, const Raster& raster);

// Temporal split (beyond the paper): mushrooms neither move nor merge, so
// an instance that covers most of two or more instances of the previous
// scan is caps the flood could not tell apart this time (a pin in a big
// cap's shade; two caps grown into each other). So are touching instances
// that cover them together, where the flood's line between them runs
// through a previous cap. The instance (or group) is split by a marker
// watershed on the flood surface, from the previous instances' pixels
// inside it, and its pieces are measured again. `previous_labels`: the
// previous scan's labels on the same raster (CV_32S; empty: nothing to do).
// The split is undone by a piece under `min_cap_area_mm2`, a piece not
// shaped like a cap, or two pieces that together are one disc (the flood's
// shape test: `shape_dynamic_mm`, `merge_solidity`). A piece from a
// previous cap that was not `established` (found in two scans or more: a
// one-scan over-split is not) must also show a dome of its own,
// `split_min_dynamic_mm` above where it meets the others. Never makes
// fewer instances than it was given. Returns the number of instances (or
// groups) split. Watershed segmentations only.
int split_by_previous(Segmentation& seg, const cv::Mat& previous_labels, const std::vector<char>& established,
                      const Raster& raster, const SegmentConfig& config);

// Temporal re-claim (beyond the paper): a pin at the foot of a big cap
// sits on the big cap's flank in the height map, so the flood finds no peak
// of its own and the big cap's validation trims it off: a cap seen for
// scans vanishes while it still stands there. A previous cap at least three
// quarters of whose pixels are now cap foreground (cap colour and height,
// no rim) in no instance becomes an instance again: the largest connected
// part of those pixels, grown by up to `reclaim_grow_mm` into free
// foreground no higher than its own top (a pin grows; its neighbour's flank
// is higher), kept only if it is a dome (`min_dome_mm`), round enough
// (`max_elongation`) and at least `min_cap_area_mm2`. A harvested cap
// leaves casing behind and is not re-claimed; a cap that an instance holds
// in part is split_by_previous()'s. The new caps are measured, and the caps
// they touch again (their outline meets a cap there now). Returns the
// number of instances added. Watershed segmentations only (it needs their
// `foreground`); run it after split_by_previous().
int reclaim_previous(Segmentation& seg, const cv::Mat& previous_labels, const Raster& raster,
                     const SegmentConfig& config);

// Missing depth never makes a cap: removes every instance more than
// `max_unmeasured_share` of whose cells have no measured height (`height_mm`
// NaN, or `filled` non-zero: the stitcher filled them from neighbours), and
// numbers the rest 1..N again in their order. A real bed's cloud misses
// 40-60 % of its depth in ragged holes; their rims and the pieces of caps
// beside them otherwise become instances. Returns the number removed.
int drop_unmeasured(Segmentation& seg, const cv::Mat& height_mm, const cv::Mat& filled, const SegmentConfig& config);

// Where the mosaic's frames were taken from (Mosaic::camera_mm and the
// rig's height): what refit_far_sides() needs to know of the view.
struct ViewGeometry {
    std::vector<cv::Point2d> camera_mm; // optical centres, bed mm
    double camera_height_mm = 0.0;      // above the casing
    double stereo_baseline_mm = 0.0;    // the second camera's offset along bed x (0: one view)
};

// Far sides (beyond the paper): the rail moves the camera along the bed
// only, so a cap off the rail's axis is seen from the axis's side in every
// frame. Stereo depth exists only where both cameras see the surface, and
// the flank that one camera sees past the other's silhouette has none: each
// side of a cap that a camera looks outward across loses a band of its
// outline, `far_side_loss_share` x the cap's height x the tangent of that
// camera's view (the height the view's slope carries outward). The centre
// moves back by half the difference of the two sides' bands, and the
// diameter grows by 2/pi of their sum (a far half-outline pulled in by s
// takes ~D s of a disc's area). Run it last: it changes measurements, not
// labels. Returns the number of caps moved.
int refit_far_sides(Segmentation& seg, const ViewGeometry& view, const SegmentConfig& config);

// Each cap's height becomes the 97th percentile of its measured (not
// `filled`) heights averaged over a `cap_top_smooth_mm` box. measure_caps()
// takes it of the raw heights, which noise lifts: the top 3 % of a noisy
// top are its noise's upper tail (on synthetic depth, 0.76 mm high on
// tuning seed 102), where a smooth stereo surface has none. Run it before
// refit_far_sides() (which scales with height). Returns the number of caps
// measured.
int measure_cap_tops(Segmentation& seg, const cv::Mat& filled, const Raster& raster, const SegmentConfig& config);

// The light's pull along the rail (beyond the paper). The foreground test
// takes a cap's edge where it is brighter than the casing, and the lit side
// of a rolled edge is bright past the rim while the shaded side is as dark
// as the casing, so every outline, and so every centre, sits a fraction of
// a millimetre toward the light (0.2-0.35 mm on the simulator's panel).
// Depth does not see the light. In each column through the middle three
// fifths of a cap (at least `shading_min_cap_area_mm2`) whose two ends face
// casing for 5 mm (kShadingMarginMm), the middle of the label's run is compared
// with the middle of the run of depth above half the outline's height,
// both ends on measured depth; a cap gives the mean of at least 5 columns.
// The median over caps, when at least `shading_min_caps` give one, moves
// every centre along the rail by that much. Only along the rail: across
// it, the stereo baseline's far flanks (refit_far_sides) and the matcher's
// fattening move the depth's own edge. Depth filtered with the image as
// its guide (the zed backend's) takes the image's edges and reads ~0. A
// shift over `shading_max_shift_mm` is warned about and not applied. Run it
// on the final labels, before refit_far_sides(). Moves measurements, not
// labels.
ShadingShift correct_shading(Segmentation& seg, const cv::Mat& height_mm, const cv::Mat& filled, const Raster& raster,
                             const SegmentConfig& config);

const char* to_string(SegmentMethod method);

} // namespace capwatch::pipeline
