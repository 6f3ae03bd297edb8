// The stitch from frames to mosaic: checks, pair matches, the position
// solve, and one of the two compositions.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>

namespace capwatch::pipeline {

namespace detail {

void validate_frames(std::span<const Frame> frames, const PinholeCamera& camera) {
    for (size_t i = 0; i < frames.size(); ++i) {
        const Frame& f = frames[i];
        if (f.rgb.type() != CV_8UC3 || f.depth.type() != CV_16UC1)
            throw std::invalid_argument("stitch: frame " + std::to_string(i) +
                                        " must be CV_8UC3 RGB and CV_16UC1 depth");
        if (f.rgb.cols != camera.width || f.rgb.rows != camera.height || f.depth.size() != f.rgb.size())
            throw std::invalid_argument("stitch: frame " + std::to_string(i) + " is " +
                                        std::to_string(f.rgb.cols) + "x" + std::to_string(f.rgb.rows) +
                                        ", camera is " + std::to_string(camera.width) + "x" +
                                        std::to_string(camera.height));
        if (i > 0 && !(f.rail_mm > frames[i - 1].rail_mm))
            throw std::invalid_argument("stitch: frames must be in increasing rail order (frame " +
                                        std::to_string(i) + ")");
    }
}

Mosaic compose_orthographic(std::span<const Frame> frames, const std::vector<cv::Mat1b>& gray,
                            const PinholeCamera& cam, const BedRegion& region, const StitchConfig& cfg,
                            const std::vector<cv::Point2d>& cams) {
    Mosaic m;
    m.raster = raster_for_region(region, cfg.mm_per_px);
    const Raster& R = m.raster;
    OrthoGrid grid(R);
    const size_t n = frames.size();

    for (size_t i = 0; i < n; ++i) {
        // Each frame offers the bed rows within `average_reach_mm` of its
        // centre (at least to its neighbours' centres): their heights
        // average, and a hole in one frame's depth (an occlusion strip) is
        // filled by another that saw the point.
        const double reach = std::max(cfg.average_reach_mm,
                                      n > 1 ? std::abs(cams[std::min(i + 1, n - 1)].y - cams[i == 0 ? 0 : i - 1].y) / 2 : 0.0);
        const double y_end = R.y0_mm + R.height * R.mm_per_px_y;
        const double lo = i == 0 ? R.y0_mm : std::max(R.y0_mm, cams[i].y - reach);
        const double hi = i + 1 == n ? y_end : std::min(y_end, cams[i].y + reach);
        const cv::Rect win = frame_window(cam, cams[i], R.x0_mm, R.x0_mm + R.width * R.mm_per_px_x, lo, hi,
                                          cfg.min_height_mm, cfg.max_height_mm);
        SplatParams p{&cam, &cfg, cams[i], static_cast<uint8_t>(i), &cams, &gray[i]};
        splat(frames[i], win, p, grid);
    }
    fill_sampling_gaps(grid);
    const int reach = static_cast<int>(std::floor(cfg.fill_reach_mm / R.mm_per_px_x));
    cv::Mat1i source;
    m.filled = fill_holes(grid.height, reach, source);

    // Colour. A measured cell samples its owner (the nadir-nearest frame
    // that saw it) where the surface point projects, bilinear. A cell whose
    // height was filled or is unknown takes the nadir-nearest frame that
    // sees the point unblocked (its depth there is not much nearer); where
    // every frame's ray hits something first (the casing behind a tall cap,
    // away from the rail), it takes the colour of the cell its height was
    // filled from. Otherwise a ghost of the cap would be painted there.
    m.rgb.create(R.height, R.width, CV_8UC3);
    m.rgb.setTo(cv::Scalar::all(0));
    m.height_mm = grid.height;
    const float fx = static_cast<float>(cam.fx), fy = static_cast<float>(cam.fy);
    const float cx = static_cast<float>(cam.cx), cy = static_cast<float>(cam.cy);
    const float height_mm = static_cast<float>(cam.height_mm);
    const float unit = static_cast<float>(cam.depth_unit_mm);
    constexpr float kBlockedMm = 8.0f; // a frame's depth this much nearer: the ray is blocked
    // Samples frame fi at the surface point above cell (r, c) at height h;
    // false if the point projects outside the frame, or (when `check`) a
    // nearer surface blocks the frame's view of it.
    // (Per column and per row and frame, the bed offsets are computed once;
    // the arithmetic per cell is as it was, so the colours are too.)
    std::vector<double> col_x(static_cast<size_t>(R.width));
    for (int c = 0; c < R.width; ++c)
        col_x[static_cast<size_t>(c)] = R.x_of(c);
    std::vector<float> row_dy(n); // fy * (bed y of the row - frame's y), for the row being coloured
    const bool straight = cam.as_reported();
    const float depth_scale = static_cast<float>(cam.depth_scale);
    double row_y = 0.0; // bed y of the row being coloured (tilted rigs)
    auto sample = [&](size_t fi, int c, float h, bool check, cv::Vec3b& out) {
        float u, v, z;
        if (straight) {
            z = height_mm - h;
            const float inv_z = 1.0f / z;
            u = cx + fx * static_cast<float>(col_x[static_cast<size_t>(c)] - cams[fi].x) * inv_z;
            v = cy + row_dy[fi] * inv_z;
        } else {
            double ud, vd, zd;
            if (!cam.project(col_x[static_cast<size_t>(c)] - cams[fi].x, row_y - cams[fi].y, h, ud, vd, zd))
                return false;
            u = static_cast<float>(ud);
            v = static_cast<float>(vd);
            z = static_cast<float>(zd);
        }
        if (!(u >= 0.0f && v >= 0.0f)) // then truncation is floor
            return false;
        const int u0 = static_cast<int>(u), v0 = static_cast<int>(v);
        if (u0 + 1 >= cam.width || v0 + 1 >= cam.height)
            return false;
        if (check) {
            const uint16_t d = frames[fi].depth.at<uint16_t>(static_cast<int>(v + 0.5f), static_cast<int>(u + 0.5f));
            if (d && static_cast<float>(d) * unit < (z - kBlockedMm) * depth_scale)
                return false;
        }
        const float au = u - static_cast<float>(u0), av = v - static_cast<float>(v0);
        const cv::Mat& img = frames[fi].rgb;
        const uint8_t* p0 = img.ptr<uint8_t>(v0) + 3 * u0;
        const uint8_t* p1 = p0 + img.step[0];
        for (int ch = 0; ch < 3; ++ch) {
            const float top = p0[ch] + au * (p0[ch + 3] - p0[ch]);
            const float bot = p1[ch] + au * (p1[ch + 3] - p1[ch]);
            out[ch] = static_cast<uint8_t>(top + av * (bot - top) + 0.5f);
        }
        return true;
    };
    int unknown = 0;
    std::vector<std::pair<int, int>> hidden; // cells no frame sees unblocked
    std::vector<size_t> by_nadir(n);
    for (int r = 0; r < R.height; ++r) {
        const double y = R.y_of(r);
        row_y = y;
        for (size_t i = 0; i < n; ++i) {
            by_nadir[i] = i;
            row_dy[i] = fy * static_cast<float>(y - cams[i].y);
        }
        std::sort(by_nadir.begin(), by_nadir.end(),
                  [&](size_t a, size_t b) { return std::abs(cams[a].y - y) < std::abs(cams[b].y - y); });
        auto* out = m.rgb.ptr<cv::Vec3b>(r);
        const float* hrow = grid.height.ptr<float>(r);
        const uint8_t* orow = grid.owner.ptr<uint8_t>(r);
        for (int c = 0; c < R.width; ++c) {
            const float h = hrow[c];
            if (!std::isnan(h) && orow[c] != 255 && !m.filled.at<uint8_t>(r, c)) {
                sample(orow[c], c, h, false, out[c]);
                continue;
            }
            unknown += std::isnan(h);
            const float hh = std::isnan(h) ? 0.0f : h;
            bool done = false;
            for (size_t k = 0; k < std::min<size_t>(n, 4) && !done; ++k)
                done = sample(by_nadir[k], c, hh, true, out[c]);
            if (!done)
                hidden.emplace_back(r, c);
        }
    }
    for (const auto& [r, c] : hidden) {
        const int from = source(r, c);
        if (from >= 0)
            m.rgb.at<cv::Vec3b>(r, c) = m.rgb.at<cv::Vec3b>(from / R.width, from % R.width);
    }
    const double cells = double(R.width) * double(R.height);
    const double unknown_share = cells > 0 ? unknown / cells : 0.0;
    if (unknown_share > 0.5)
        m.warnings.push_back("no depth for " + std::to_string(static_cast<int>(unknown_share * 100)) +
                             "% of the bed: heights there are unknown");
    return m;
}

Mosaic compose_row_append(std::span<const Frame> frames, const PinholeCamera& cam, const BedRegion& region,
                          const std::vector<cv::Point2d>& cams) {
    // Frame pixel grid at the casing plane, frame 0's position as origin.
    const double sx = cam.mm_per_px_x(), sy = cam.mm_per_px_y();
    const size_t n = frames.size();
    std::vector<int> off_x(n), off_y(n);
    for (size_t i = 0; i < n; ++i) {
        off_x[i] = static_cast<int>(std::lround((cams[i].x - cams[0].x) / sx));
        off_y[i] = static_cast<int>(std::lround((cams[i].y - cams[0].y) / sy));
    }
    const int min_x = *std::min_element(off_x.begin(), off_x.end());
    const int max_x = *std::max_element(off_x.begin(), off_x.end());
    const int full_w = cam.width + (max_x - min_x);
    const int full_h = cam.height + off_y.back();
    cv::Mat rgb(full_h, full_w, CV_8UC3, cv::Scalar::all(0));
    cv::Mat1f height(full_h, full_w, kUnknown);
    int filled_to = 0; // mosaic rows below this are taken
    for (size_t i = 0; i < n; ++i) {
        // The paper appends each new frame's bottom rows below what is there.
        const int first_row = std::max(0, filled_to - off_y[i]);
        for (int v = first_row; v < cam.height; ++v) {
            const int mr = v + off_y[i];
            if (mr < 0 || mr >= full_h)
                continue;
            const auto* src = frames[i].rgb.ptr<cv::Vec3b>(v);
            const auto* dsrc = frames[i].depth.ptr<uint16_t>(v);
            auto* dst = rgb.ptr<cv::Vec3b>(mr);
            float* hdst = height.ptr<float>(mr);
            for (int u = 0; u < cam.width; ++u) {
                const int mc = u + off_x[i] - min_x;
                dst[mc] = src[u];
                hdst[mc] = dsrc[u] ? static_cast<float>(cam.height_mm - dsrc[u] * cam.depth_unit_mm) : kUnknown;
            }
        }
        filled_to = std::max(filled_to, cam.height + off_y[i]);
    }
    // Raster of the full mosaic: pixel (c, r) is at the casing-plane point of
    // frame 0's pixel (c + min_x, r) seen from frame 0's position.
    Raster full;
    full.mm_per_px_x = sx;
    full.mm_per_px_y = sy;
    full.x0_mm = cams[0].x + (min_x - cam.cx - 0.5) * sx;
    full.y0_mm = cams[0].y + (-cam.cy - 0.5) * sy;
    const int c0 = std::clamp(static_cast<int>(std::floor(full.u_of(region.x_min_mm) + 0.5)), 0, full_w);
    const int c1 = std::clamp(static_cast<int>(std::ceil(full.u_of(region.x_max_mm) + 0.5)), 0, full_w);
    const int r0 = std::clamp(static_cast<int>(std::floor(full.v_of(region.y_min_mm) + 0.5)), 0, full_h);
    const int r1 = std::clamp(static_cast<int>(std::ceil(full.v_of(region.y_max_mm) + 0.5)), 0, full_h);
    Mosaic m;
    m.method = StitchMethod::RowAppend;
    const cv::Rect crop(c0, r0, std::max(0, c1 - c0), std::max(0, r1 - r0));
    m.rgb = rgb(crop).clone();
    m.height_mm = height(crop).clone();
    m.raster = full;
    m.raster.x0_mm = full.x0_mm + c0 * sx;
    m.raster.y0_mm = full.y0_mm + r0 * sy;
    m.raster.width = crop.width;
    m.raster.height = crop.height;
    return m;
}

} // namespace detail

using namespace detail;

namespace {

// The rig solve, second half: the depth scale. Two measurements, each the
// sum of two unknowns (in logs, all small): the casing's depth against the
// reported height is depth scale minus height error; the matched steps
// (measured with the plane's scale) against the rail's are depth scale plus
// rail scale error. With each unknown's sigma as its prior, the most likely
// depth scale is the weighted mean below. The matched steps are rescaled to
// it, and the camera's height follows from the casing's depth. The bins'
// width, measured at the plane's scale, is a third: a world read x too
// small means a depth scale x larger. Returns the steps' gain: what the
// solved scale makes of a step measured at the reported height.
double solve_scale(RigSolve& rig, double plane_log_scale, const BinWidthFit& width, std::vector<double>& step_x,
                 std::vector<double>& step_y, std::span<const uint8_t> use, std::span<const double> rail,
                 const PinholeCamera& camera, const StitchConfig& cfg) {
    rig.pairs_used = static_cast<int>(std::count(use.begin(), use.end(), uint8_t{1}));
    const double wa = 1.0 / (cfg.depth_scale_sigma * cfg.depth_scale_sigma);
    const double sb = cfg.height_sigma_mm / camera.height_mm;
    const double wb = 1.0 / (sb * sb);
    double num = wb * plane_log_scale, den = wa + wb;
    if (width.ok && cfg.bin_width_mm > 0.0) {
        const double known = cfg.bin_width_sigma_mm / cfg.bin_width_mm, read = width.sd_mm / width.width_mm;
        const double ww = 1.0 / (known * known + read * read);
        num += ww * (plane_log_scale + std::log(width.width_mm / cfg.bin_width_mm));
        den += ww;
    }
    if (rig.pairs_used >= 2) {
        // The rail's scale against the steps: the slope of the positions
        // with the slope all but free. Each stop's rail error enters it
        // through the ends of the chain only, and its standard error says
        // how much (a short chain, or one broken by fallbacks, says little).
        const LineSolve free = solve_positions_on_line(rail, step_y, use, cfg.rail_sigma_mm, cfg.match_sigma_mm,
                                                       1.0, 1.0);
        if (free.slope > 0.5) {
            const double steps_log_scale = plane_log_scale + std::log(free.slope);
            const double sd = free.slope_sd / free.slope;
            const double we = 1.0 / (cfg.rail_scale_sigma * cfg.rail_scale_sigma + sd * sd);
            num += we * steps_log_scale;
            den += we;
        }
    }
    const double log_scale = num / den;
    rig.depth_scale = std::exp(log_scale);
    rig.height_mm = rig.casing_distance_mm / rig.depth_scale;
    const double gain = std::exp(plane_log_scale - log_scale);
    if (width.ok) {
        rig.bin_width_mm = width.width_mm * gain;
        rig.bin_width_sd_mm = width.sd_mm * gain;
        if (cfg.bin_width_mm > 0.0)
            rig.bin_width_residual_mm = rig.bin_width_mm - cfg.bin_width_mm;
    }
    for (size_t i = 0; i < step_x.size(); ++i) {
        step_x[i] *= gain;
        step_y[i] *= gain;
    }
    return gain;
}

// A matched step far from what the other steps say about the rail may be
// a false peak (stereo depth over the gap between bins: steps 1.5-3.5 mm
// long, scored 0.5-0.7 where the others score ~0.9, and a rail scale solved
// from them 0.2-0.7 % long) or a real slip of the carriage (seed 301: one
// step 1.4 mm long, the rest short by as much together). The steps' own
// scatter is the rail stops' (tenths of a millimetre): a step more than
// kStrayScatters robust standard deviations (1.4826 MAD), and at least
// kMinStrayMm, from the median departure from the rail, on either axis, is
// stray; one scored kLowScore under the median score is doubtful.
struct SuspectSteps {
    std::vector<size_t> stray, doubtful;
    cv::Point2d centre_mm, bound_mm; // the median departure from the rail, and how far a step may lie from it
    // How far from the centre, in bounds, on the farther axis (<= 1: within them).
    double strayness(cv::Point2d departure) const {
        return std::max(std::abs(departure.x - centre_mm.x) / bound_mm.x,
                        std::abs(departure.y - centre_mm.y) / bound_mm.y);
    }
};

SuspectSteps suspect_steps(std::span<const double> step_x, std::span<const double> step_y,
                           std::span<const cv::Point2d> reported, std::span<const uint8_t> use,
                           std::span<const PairOffset> pairs) {
    constexpr double kStrayScatters = 3.0, kMinStrayMm = 1.0, kLowScore = 0.15;
    constexpr size_t kMinSteps = 6;
    SuspectSteps out;
    std::array<std::vector<double>, 3> value; // departure x, y; score
    for (size_t i = 0; i < use.size(); ++i)
        if (use[i]) {
            value[0].push_back(step_x[i] - (reported[i + 1].x - reported[i].x));
            value[1].push_back(step_y[i] - (reported[i + 1].y - reported[i].y));
            value[2].push_back(pairs[i].score);
        }
    if (value[0].size() < kMinSteps)
        return out;
    std::array<double, 2> centre{}, bound{};
    for (size_t a = 0; a < 2; ++a) {
        centre[a] = median_of(value[a]);
        std::vector<double> spread;
        for (const double d : value[a])
            spread.push_back(std::abs(d - centre[a]));
        bound[a] = std::max(kMinStrayMm, kStrayScatters * 1.4826 * median_of(spread));
    }
    const double low_score = median_of(value[2]) - kLowScore;
    out.centre_mm = {centre[0], centre[1]};
    out.bound_mm = {bound[0], bound[1]};
    for (size_t i = 0; i < use.size(); ++i) {
        if (!use[i])
            continue;
        if (out.strayness(cv::Point2d(step_x[i], step_y[i]) - (reported[i + 1] - reported[i])) > 1.0)
            out.stray.push_back(i);
        else if (pairs[i].score < low_score)
            out.doubtful.push_back(i);
    }
    return out;
}

} // namespace

Mosaic stitch(std::span<const Frame> frames, const PinholeCamera& camera, const BedRegion& region,
              const StitchConfig& config, const RigSolve* previous) {
    if (frames.empty())
        throw std::invalid_argument("stitch: no frames");
    if (frames.size() > 255)
        throw std::invalid_argument("stitch: more than 255 frames");
    validate_frames(frames, camera);

    const size_t n = frames.size();
    std::vector<cv::Point2d> reported(n);
    for (size_t i = 0; i < n; ++i)
        reported[i] = {0.0, frames[i].rail_mm};

    // The orthographic method needs gray only where the bed region can
    // appear (any plausible height, the edge guard's reach beside it), about
    // half the frame; the paper's matches strips the frame's full width.
    cv::Rect band(0, 0, camera.width, camera.height);
    if (config.method == StitchMethod::Orthographic) {
        const double z_near = camera.height_mm - config.max_height_mm;
        const double reach_px = std::max(std::abs(region.x_min_mm), std::abs(region.x_max_mm)) * camera.fx / z_near;
        // (A tilted rig sees the region shifted: 40 px holds 3 deg.)
        const int margin = config.edge_guard_px + 12 + (config.self_calibrate ? 40 : 0);
        const int col0 = std::clamp(static_cast<int>(camera.cx - reach_px) - margin, 0, camera.width);
        const int col1 = std::clamp(static_cast<int>(camera.cx + reach_px) + margin, col0, camera.width);
        band = cv::Rect(col0, 0, col1 - col0, camera.height);
    }
    std::vector<cv::Mat1b> gray(n);
    for (size_t i = 0; i < n; ++i) {
        gray[i].create(camera.height, camera.width);
        gray[i].setTo(0);
        cv::Mat dst = gray[i](band);
        cv::cvtColor(frames[i].rgb(band), dst, cv::COLOR_BGR2GRAY);
    }

    std::vector<std::string> warnings;
    // The rig solve, first half: roll, pitch and the depth to the casing.
    RigSolve rig;
    PinholeCamera cam = camera;
    const bool calibrate = config.method == StitchMethod::Orthographic && config.self_calibrate;
    double plane_log_scale = 0.0; // ln(depth to the casing / reported height)
    if (calibrate) {
        const CasingPlane plane = fit_casing_plane(frames, band, camera, config);
        constexpr double kDeg = 180.0 / 3.14159265358979323846;
        const double roll = std::asin(std::clamp(-plane.normal[0], -1.0, 1.0)) * kDeg;
        const double pitch = std::atan2(-plane.normal[1], plane.normal[2]) * kDeg;
        plane_log_scale = plane.ok ? std::log(plane.distance_mm / camera.height_mm) : 0.0;
        // Past these the rig is not merely off but mounted wrong, or the
        // "casing" is something else: use it as reported and say so.
        constexpr double kMaxTiltDeg = 5.0, kMaxLogScale = 0.1;
        if (!plane.ok)
            rig.note = plane.note;
        else if (std::abs(roll) > kMaxTiltDeg || std::abs(pitch) > kMaxTiltDeg || std::abs(plane_log_scale) > kMaxLogScale)
            rig.note = "the casing plane is implausible (roll " + std::to_string(roll) + " deg, pitch " +
                       std::to_string(pitch) + " deg, " + std::to_string(plane.distance_mm) + " mm away)";
        // The rig barely changes between scans: a plane that disagrees with
        // the previous scan's solve is more likely misread (a bed gone
        // strange, the depth failing) than a rig that moved. Its rig is
        // carried, and the gate says so.
        const RigGate gate;
        double roll_used = roll, pitch_used = pitch, distance_used = plane.distance_mm;
        if (previous && previous->solved && previous->casing_distance_mm > 0.0) {
            std::string why = rig.note;
            if (why.empty() && (std::abs(roll - previous->roll_deg) > gate.max_tilt_change_deg ||
                                std::abs(pitch - previous->pitch_deg) > gate.max_tilt_change_deg ||
                                std::abs(plane.distance_mm / previous->casing_distance_mm - 1.0) > gate.max_depth_scale_change))
                why = "the casing plane (roll " + std::to_string(roll) + " deg, pitch " + std::to_string(pitch) +
                      " deg, " + std::to_string(plane.distance_mm) + " mm away) disagrees with the previous scan's";
            if (!why.empty()) {
                rig.carried = true;
                rig.note = why + "; the previous scan's rig is carried";
                roll_used = previous->roll_deg;
                pitch_used = previous->pitch_deg;
                distance_used = previous->casing_distance_mm;
                plane_log_scale = std::log(distance_used / camera.height_mm);
            }
        }
        if (rig.note.empty() || rig.carried) {
            // The yaw, from the rims, with the roll and pitch taken out.
            double yaw = previous && previous->solved ? previous->yaw_deg : 0.0;
            const bool plane_carried = rig.carried;
            if (config.solve_yaw) {
                PinholeCamera untwisted = cam;
                untwisted.tilt = rig_tilt(roll_used, pitch_used);
                untwisted.depth_scale = std::exp(plane_log_scale);
                const YawFit fit = fit_yaw_from_rims(frames, untwisted, distance_used);
                if (!fit.ok) {
                    rig.note += std::string(rig.note.empty() ? "" : "; ") + fit.note +
                                (previous && previous->solved ? ": the previous scan's yaw is carried" : "");
                } else if (previous && previous->solved && previous->rim_lines > 0 &&
                           std::abs(fit.yaw_deg - previous->yaw_deg) > gate.max_yaw_change_deg) {
                    rig.note += std::string(rig.note.empty() ? "" : "; ") + "the rims' yaw (" +
                                std::to_string(fit.yaw_deg) + " deg) disagrees with the previous scan's; it is carried";
                    rig.carried = true;
                } else {
                    yaw = fit.yaw_deg;
                    rig.rim_lines = fit.lines_used;
                    rig.yaw_sd_deg = fit.yaw_sd_deg;
                }
                // The plane's normal was read as if there were no yaw: a
                // yawed camera sees the roll and pitch turned by it.
                if (!plane_carried) {
                    const cv::Vec3d up = rig_tilt(0.0, 0.0, yaw).t() * plane.normal;
                    roll_used = std::asin(std::clamp(-up[0], -1.0, 1.0)) * kDeg;
                    pitch_used = std::atan2(-up[1], up[2]) * kDeg;
                }
            }
            rig.solved = true;
            rig.yaw_deg = yaw;
            rig.roll_deg = roll_used;
            rig.pitch_deg = pitch_used;
            rig.casing_distance_mm = distance_used;
            rig.height_mm = camera.height_mm;
            rig.plane_rms_mm = plane.rms_mm;
            rig.plane_samples = plane.samples;
            cam.tilt = rig_tilt(roll_used, pitch_used, yaw);
            cam.depth_scale = std::exp(plane_log_scale);
        }
        // (Not a warning: a scan's warnings make it partial, and this is the
        // geometry's state, which rig_concern() reports and the database keeps.)
    }

    std::vector<HeightSpan> spans(n, HeightSpan{config.min_height_mm, config.max_height_mm});
    if (config.method == StitchMethod::Orthographic)
        for (size_t i = 0; i < n; ++i)
            spans[i] = frame_heights(frames[i], band, cam, config);

    std::vector<PairOffset> pairs(n - 1);
    std::vector<double> step_x(n - 1), step_y(n - 1);
    std::vector<uint8_t> use(n - 1);
    for (size_t i = 0; i + 1 < n; ++i) {
        const PairMatch pm = config.method == StitchMethod::Orthographic
                                 ? match_pair_ortho(frames[i], gray[i], spans[i], frames[i + 1], gray[i + 1],
                                                    spans[i + 1], reported[i], reported[i + 1], cam, region,
                                                    config)
                                 : match_pair_frames(gray[i], gray[i + 1], reported[i], reported[i + 1], camera,
                                                     config);
        PairOffset& po = pairs[i];
        const cv::Point2d predicted = reported[i + 1] - reported[i];
        po.predicted_px = {predicted.x * camera.fx / camera.height_mm, predicted.y * camera.fy / camera.height_mm};
        po.score = pm.match.score;
        po.fell_back = !pm.match.ok;
        po.reason = pm.match.reason;
        const cv::Point2d step = po.fell_back ? predicted : pm.step_mm;
        po.offset_px = {step.x * camera.fx / camera.height_mm, step.y * camera.fy / camera.height_mm};
        step_x[i] = step.x;
        step_y[i] = step.y;
        use[i] = !po.fell_back;
        if (po.fell_back)
            warnings.push_back("frames " + std::to_string(i) + "-" + std::to_string(i + 1) +
                               ": using the rail's offset (" + po.reason + ")");
    }

    // A stray or doubtful step gets a second opinion from the strips at the
    // frames' edges. Agreeing with it, the step stands (a stray one is a
    // real slip); nearer the other steps, the second opinion replaces it;
    // else a stray step is left out, and the rail's prior spans it.
    if (config.method == StitchMethod::Orthographic) {
        const SuspectSteps suspect = suspect_steps(step_x, step_y, reported, use, pairs);
        constexpr double kSameStepMm = 0.5;
        const auto second_opinion = [&](size_t i, bool stray) {
            const PairMatch edges = match_pair_ortho(frames[i], gray[i], spans[i], frames[i + 1], gray[i + 1],
                                                     spans[i + 1], reported[i], reported[i + 1], cam, region,
                                                     config, PairStrips::EdgesOnly);
            const cv::Point2d first(step_x[i], step_y[i]), rail = reported[i + 1] - reported[i];
            if (edges.match.ok && cv::norm(edges.step_mm - first) <= kSameStepMm)
                return;
            PairOffset& po = pairs[i];
            const double edges_off = suspect.strayness(edges.step_mm - rail);
            if (edges.match.ok && edges_off <= 1.0 && edges_off < suspect.strayness(first - rail)) {
                step_x[i] = edges.step_mm.x;
                step_y[i] = edges.step_mm.y;
                po.score = edges.match.score;
                po.offset_px = {step_x[i] * camera.fx / camera.height_mm, step_y[i] * camera.fy / camera.height_mm};
                po.second_opinion = true;
            } else if (stray) {
                use[i] = 0;
                po.left_out = true;
            }
        };
        for (const size_t i : suspect.stray)
            second_opinion(i, true);
        for (const size_t i : suspect.doubtful)
            second_opinion(i, false);
    }

    std::vector<double> rep_x(n), rep_y(n);
    for (size_t i = 0; i < n; ++i) {
        rep_x[i] = reported[i].x;
        rep_y[i] = reported[i].y;
    }
    std::vector<double> xs, ys;
    if (rig.solved) {
        // (Measured even where the width is not known: stitch.json shows it,
        // to be checked against a tape.)
        const BinWidthFit width = measure_bin_width(frames, cam, rig.casing_distance_mm);
        if (!width.ok && config.bin_width_mm > 0.0)
            rig.note += std::string(rig.note.empty() ? "" : "; ") + width.note + ": the scale rests on the height";
        const double step_gain = solve_scale(rig, plane_log_scale, width, step_x, step_y, use, rep_y, camera, config);
        cam.depth_scale = rig.depth_scale;
        cam.height_mm = rig.height_mm;
        // Across the bed the positions lie on the drift's line, along it on
        // the rail's scale: both are free, so a steady drift or a rail that
        // is long is followed, not pulled back to the reported positions.
        // The drift is carried: the previous scan's solve is this one's prior.
        const bool carry = previous && previous->solved;
        const LineSolve sx = solve_positions_on_line(
            rep_y, step_x, use, config.rail_sigma_mm, config.match_sigma_mm,
            carry ? previous->drift_mm_per_m / 1000.0 : 0.0,
            (carry ? config.drift_carry_sigma_mm_per_m : config.drift_sigma_mm_per_m) / 1000.0);
        xs = sx.position_mm;
        rig.drift_mm_per_m = sx.slope * 1000.0;
        bool rail_solved = false;
        if (config.solve_rail_scale) {
            // The rail's scale is carried like the drift: one scan reads it
            // to ~0.04 % (e.g. 0.13-0.26 % on a rail 0.3 % long), and a
            // reading that crossed the bound below by chance was followed.
            const bool carry_rail = carry && previous->rail_scale_read > 0.0;
            const LineSolve sy = solve_positions_on_line(
                rep_y, step_y, use, config.rail_sigma_mm, config.match_sigma_mm,
                carry_rail ? previous->rail_scale_read : 1.0,
                carry_rail ? config.rail_scale_carry_sigma : config.rail_scale_sigma);
            rig.rail_scale_read = sy.slope;
            // A scale this near the reported one is within the matcher's own
            // bias, and the reported rail is kept. A rail already followed
            // is let go only at half the bound (no flipping between the two
            // from scan to scan near it). That is judged on the steps at the
            // reported height, where the bias was measured: the solved height
            // moves them too (by the bins' width: up to 0.1 % where an image
            // places the rims only to the pixel), and on a rail as reported
            // that tipped the reading over the bound.
            const bool followed_before = previous && previous->solved && previous->rail_scale != 1.0;
            const double bound = (followed_before ? 0.5 : 1.0) * config.rail_scale_min_error;
            if (std::abs(sy.slope / step_gain - 1.0) >= bound) {
                ys = sy.position_mm;
                rig.rail_scale = sy.slope;
                rail_solved = true;
            }
        }
        if (!rail_solved)
            ys = solve_positions(rep_y, step_y, use, config.rail_sigma_mm, config.match_sigma_mm);
        double sq = 0.0;
        for (size_t i = 0; i + 1 < n; ++i)
            if (use[i]) {
                const double ex = xs[i + 1] - xs[i] - step_x[i], ey = ys[i + 1] - ys[i] - step_y[i];
                sq += ex * ex + ey * ey;
            }
        rig.step_rms_mm = rig.pairs_used > 0 ? std::sqrt(sq / (2.0 * rig.pairs_used)) : 0.0;
    } else {
        xs = solve_positions(rep_x, step_x, use, config.rail_sigma_mm, config.match_sigma_mm);
        ys = solve_positions(rep_y, step_y, use, config.rail_sigma_mm, config.match_sigma_mm);
    }
    std::vector<cv::Point2d> cams(n);
    for (size_t i = 0; i < n; ++i)
        cams[i] = {xs[i], ys[i]};

    Mosaic m = config.method == StitchMethod::Orthographic
                   ? compose_orthographic(frames, gray, cam, region, config, cams)
                   : compose_row_append(frames, camera, region, cams);
    m.pairs = std::move(pairs);
    m.camera_mm = std::move(cams);
    m.rig = rig;
    warnings.insert(warnings.end(), m.warnings.begin(), m.warnings.end());
    m.warnings = std::move(warnings);
    return m;
}

cv::Mat mosaic_depth_image(const Mosaic& mosaic, const PinholeCamera& camera) {
    cv::Mat out(mosaic.height_mm.size(), CV_16UC1, cv::Scalar(0));
    for (int r = 0; r < out.rows; ++r) {
        const float* h = mosaic.height_mm.ptr<float>(r);
        auto* d = out.ptr<uint16_t>(r);
        for (int c = 0; c < out.cols; ++c)
            if (!std::isnan(h[c]))
                d[c] = cv::saturate_cast<uint16_t>((camera.height_mm - h[c]) / camera.depth_unit_mm);
    }
    return out;
}

} // namespace capwatch::pipeline
