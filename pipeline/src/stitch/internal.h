#pragma once
// What the stitcher's files share: the orthographic grid frames are splatted
// into, the per-frame height span, pair matching and the two compositions.
// Not installed; include only from pipeline/src/stitch/.

#include "capwatch/pipeline/stitch.h"

#include <opencv2/core.hpp>

#include <algorithm>
#include <cstdint>
#include <limits>
#include <span>
#include <vector>

namespace capwatch::pipeline::detail {

inline constexpr float kUnknown = std::numeric_limits<float>::quiet_NaN();

inline double median_of(std::vector<double> v) {
    if (v.empty())
        return 0.0;
    const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::nth_element(v.begin(), mid, v.end());
    return *mid;
}

void validate_frames(std::span<const Frame> frames, const PinholeCamera& camera);

// A bed-aligned grid that frame pixels are splatted into.
struct OrthoGrid {
    Raster raster;
    cv::Mat1f height;     // max height of the samples kept; NaN = none
    cv::Mat1f value_sum;  // gray value sum of the samples kept (matching grids)
    cv::Mat1f count;      // number of samples averaged into the cell
    cv::Mat1b owner;      // frame index of the kept samples (mosaic grid); 255 = none

    explicit OrthoGrid(const Raster& r)
        : raster(r), height(r.height, r.width, kUnknown), value_sum(r.height, r.width, 0.0f),
          count(r.height, r.width, 0.0f), owner(r.height, r.width, uint8_t{255}) {}
};

// Samples within this many mm of a cell's highest sample are averaged (depth
// noise); a sample higher than that replaces them (it occludes them).
inline constexpr float kSameSurfaceMm = 4.0f;

// The frame rows and columns whose pixels can land in bed box [x0,x1]x[y0,y1]
// for any surface height in [h_min, h_max].
cv::Rect frame_window(const PinholeCamera& cam, cv::Point2d cam_pos, double x0, double x1, double y0,
                      double y1, double h_min, double h_max);

// The heights one frame's trusted depth spans (within the configured
// plausible range), so its pixel windows need not allow for any plausible
// height: at the full range a window is about a quarter larger than the
// caps and casing a frame sees need.
struct HeightSpan {
    double lo_mm, hi_mm;
};

HeightSpan frame_heights(const Frame& frame, const cv::Rect& band, const PinholeCamera& cam, const StitchConfig& cfg);

// How one frame is splatted into a grid.
struct SplatParams {
    const PinholeCamera* cam;
    const StitchConfig* cfg;
    cv::Point2d cam_pos;                                // where the frame was taken, bed mm
    uint8_t frame_index = 0;
    const std::vector<cv::Point2d>* all_cams = nullptr; // set: track the nadir-nearest owner of each cell
    const cv::Mat1b* gray = nullptr;                    // the frame's gray image: cell values, edge guard
    bool edge_guard = true;                             // drop fattened depth (see for_each_trusted_sample)
    // Each sample goes to the four cells around it with bilinear weights,
    // not to the one it lands in. Matching grids need it: with one sample a
    // cell, taking the cell it lands in moves each sample by up to half a
    // cell, by an amount set by where the frame's pixel lattice falls on the
    // grid, which differs between two frames: the correlation peak then
    // locks to whole cells (measured on a flat, noiseless bed: 60 mm steps
    // read 55 or 56 cells, never the true 55.5).
    // No owners are kept.
    bool tent = false;
};

// Back-projects the trusted samples of `window` of one frame into `grid`.
void splat(const Frame& frame, const cv::Rect& window, const SplatParams& p, OrthoGrid& grid);

// Fills single-cell gaps left by the frame's pixel pitch being coarser than
// the grid: a cell with no sample but at least 5 of 8 neighbours with one
// lies on a surface some frame saw, and takes their mean.
void fill_sampling_gaps(OrthoGrid& grid);

// Fills unknown heights from known neighbours, lowest first (a priority
// flood): holes beside caps are the casing the cap hid (occlusion) or
// blurred (edge fattening), so the lower side of a hole fills it. A cell is
// filled only within `reach` cells of a measured one. Farther than that (the
// floor hidden behind a bin, the far side of a tall cap at the bed's edge)
// no frame saw: it stays unknown. (The holes beside touching caps join into
// one web across the bed, so the size of a hole cannot tell a hole from an
// unseen region; the distance can.) Returns the mask of cells filled;
// `source` gets, for each filled cell, the index of the measured cell its
// height came from (-1 elsewhere): the colour of hidden cells.
cv::Mat1b fill_holes(cv::Mat1f& height, int reach, cv::Mat1i& source);


// The mean gray value of each cell of `rect` and whether any sample landed in
// it. With `max_height_mm` > 0, cells higher or lower than that, or within 2
// cells of a height step larger than that, count as empty too.
struct GridValues {
    cv::Mat1f value;
    cv::Mat1b valid; // 1 where a sample landed
};
GridValues grid_values(const OrthoGrid& grid, const cv::Rect& rect, double max_height_mm = 0);

// Normalised cross-correlation of `templ` over `search` counting only the
// cells valid in both (Padfield, "Masked object registration in the Fourier
// domain", 2012, in the spatial domain): holes, such as the casing a cap or
// rim hides from one view and not the other, add nothing and make no edge.
// Shifts where under `min_overlap` of the template's valid cells overlap
// valid search cells score -1. Otherwise as match_template.
MatchResult match_template_masked(const GridValues& search, const GridValues& templ, double min_score,
                                  double min_overlap = 0.5);

// The peak of a score surface as a MatchResult: refused under `min_score` or
// on the edge of the surface, else refined to sub-pixel through the peak and
// its neighbours: by a parabola, or with `gaussian` by a parabola through the
// scores' logarithms. A parabola reads a shift between whole cells short,
// toward the nearer whole cell (measured on the casing strips: a 0.17-cell
// drift a step read 11 % short; the Gaussian 4 %, as much as a second pass
// splatted at the measured step, at a third of the cost).
MatchResult peak_of(const cv::Mat1f& result, double min_score, bool gaussian = false);

// Matches pair (i, i+1) in the orthographic domain: the bed footprint of
// frame i's bottom strip, back-projected with its own depth, is found in the
// back-projection of frame i+1 around the rail-predicted position. Returns
// the measured displacement c[i+1] - c[i] in bed mm.
struct PairMatch {
    cv::Point2d step_mm;
    MatchResult match;
    double casing_share = 0.0; // the template's cells compared (casing), over a whole strip's
};

// The strip halfway between the two stops first (MiddleFirst); where it
// fails, or with EdgesOnly (a second opinion on a step the middle strip
// gave), the bottom strip of frame a found in frame b, as the paper does
// it, or the top strip of frame b found in frame a: the one whose
// footprint lies nearer the middle of the bed first (over the far half of
// the rail the bottom strips look past the last bin), the other if that
// one fails.
enum class PairStrips { MiddleFirst, EdgesOnly };
PairMatch match_pair_ortho(const Frame& a, const cv::Mat1b& gray_a, HeightSpan h_a, const Frame& b,
                           const cv::Mat1b& gray_b, HeightSpan h_b, cv::Point2d cam_a, cv::Point2d cam_b,
                           const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg,
                           PairStrips strips = PairStrips::MiddleFirst);

// The paper's match on the raw frames: frame a's bottom strip in frame b.
PairMatch match_pair_frames(const cv::Mat1b& gray_a, const cv::Mat1b& gray_b, cv::Point2d cam_a,
                            cv::Point2d cam_b, const PinholeCamera& cam, const StitchConfig& cfg);

// The mosaic: frames splatted into a bed grid at their solved positions
// (capwatch), or rows appended at the casing plane (the paper).
Mosaic compose_orthographic(std::span<const Frame> frames, const std::vector<cv::Mat1b>& gray,
                            const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg,
                            const std::vector<cv::Point2d>& cams);
Mosaic compose_row_append(std::span<const Frame> frames, const PinholeCamera& cam, const BedRegion& region,
                          const std::vector<cv::Point2d>& cams);

} // namespace capwatch::pipeline::detail
