#include "capwatch/pipeline/segment.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <map>
#include <queue>
#include <cstdio>
#include <cmath>
#include <numeric>
#include <stdexcept>
#include <unordered_map>

namespace capwatch::pipeline {
namespace {

constexpr double kPi = 3.14159265358979323846;
// Measured on the simulated bed: 1 and 2 mm/px meet the targets, 3 mm/px
// loses 5 % of the caps, 4 mm/px merges rims and small caps.
constexpr double kFinestNeededMmPerPx = 2.0;

int odd_at_least_3(double px) { return std::max(3, 2 * static_cast<int>(std::lround(0.5 * px)) + 1); }

double median_of(std::vector<float>& v) {
    if (v.empty())
        return 0.0;
    const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
    std::nth_element(v.begin(), mid, v.end());
    return *mid;
}

// --- priority flood ----------------------------------------------------------
//
// Hand-written: cv::watershed takes 8-bit 3-channel images only, leaves -1
// lines between basins and floods everything. These floods need float
// priorities, growth limited to a mask (and, in overlap resolution, to the
// pixels an instance claims), every pixel assigned, and the level at which
// two basins meet. A bucket queue over quantised priorities keeps it O(n).
class PriorityFlood {
public:
    PriorityFlood(const cv::Mat1f& cost, float step) : m_cost(cost), m_per_level(1.0f / step) {
        double lo = 0, hi = 0;
        cv::minMaxLoc(cost, &lo, &hi);
        m_min = static_cast<float>(lo);
        const double levels = std::ceil((hi - lo) / step) + 1.0;
        m_buckets.resize(static_cast<size_t>(std::clamp(levels, 1.0, 65536.0)));
    }

    // `labels` CV_32S: >0 seeds, 0 free. can_grow(index, label) says whether a
    // free pixel may take the label; on_contact(p, q, label_p, label_q) is
    // called when a growing basin touches another.
    template <class CanGrow, class OnContact>
    void run(cv::Mat1i& labels, CanGrow&& can_grow, OnContact&& on_contact) {
        const int w = labels.cols, h = labels.rows;
        int* lab = labels.ptr<int>(0);
        for (int i = 0, n = w * h; i < n; ++i)
            if (lab[i] > 0)
                push(i, 0);
        for (size_t level = 0; level < m_buckets.size(); ++level) {
            auto& bucket = m_buckets[level];
            for (size_t k = 0; k < bucket.size(); ++k) {
                const int p = bucket[k];
                const int l = lab[p];
                const int x = p % w, y = p / w;
                const int nbr[4] = {x > 0 ? p - 1 : -1, x + 1 < w ? p + 1 : -1, y > 0 ? p - w : -1,
                                    y + 1 < h ? p + w : -1};
                for (const int q : nbr) {
                    if (q < 0)
                        continue;
                    if (lab[q] == 0) {
                        if (can_grow(q, l)) {
                            lab[q] = l;
                            push(q, level);
                        }
                    } else if (lab[q] != l) {
                        on_contact(p, q, l, lab[q]);
                    }
                }
            }
            bucket.clear();
            bucket.shrink_to_fit();
        }
    }

private:
    void push(int index, size_t at_least) {
        const float c = m_cost.ptr<float>(0)[index];
        auto level = static_cast<size_t>(std::max(0.0f, (c - m_min) * m_per_level));
        level = std::min(std::max(level, at_least), m_buckets.size() - 1);
        m_buckets[level].push_back(index);
    }

    const cv::Mat1f& m_cost;
    float m_per_level;
    float m_min = 0;
    std::vector<std::vector<int>> m_buckets;
};

struct UnionFind {
    std::vector<int> parent;
    explicit UnionFind(int n) : parent(static_cast<size_t>(n)) { std::iota(parent.begin(), parent.end(), 0); }
    int find(int a) {
        while (parent[static_cast<size_t>(a)] != a)
            a = parent[static_cast<size_t>(a)] = parent[static_cast<size_t>(parent[static_cast<size_t>(a)])];
        return a;
    }
};

// Renumbers labels (through `map_in` when given: label -> new value, <= 0
// drops it) to 1..N, keeping their order; returns N.
int compact_labels(cv::Mat1i& labels, const std::vector<int>& map_in = {}) {
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    const auto top = static_cast<size_t>(std::max(0.0, hi));
    std::vector<int> mapped(top + 1, 0);
    for (size_t l = 1; l <= top; ++l)
        mapped[l] = map_in.empty() ? static_cast<int>(l) : map_in[l];
    int mapped_top = 0;
    for (const int m : mapped)
        mapped_top = std::max(mapped_top, m);
    std::vector<int> used(static_cast<size_t>(mapped_top) + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x)
            if (row[x] > 0 && mapped[static_cast<size_t>(row[x])] > 0)
                used[static_cast<size_t>(mapped[static_cast<size_t>(row[x])])] = 1;
    }
    int next = 0;
    for (int& u : used)
        u = u ? ++next : 0;
    for (int y = 0; y < labels.rows; ++y) {
        int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x)
            row[x] = row[x] > 0 ? used[static_cast<size_t>(std::max(0, mapped[static_cast<size_t>(row[x])]))] : 0;
    }
    return next;
}

struct LabelBoxes {
    std::vector<cv::Rect> box;   // index = label
    std::vector<int> area;
};

LabelBoxes label_boxes(const cv::Mat1i& labels, int count) {
    LabelBoxes b;
    std::vector<int> x0(static_cast<size_t>(count) + 1, INT32_MAX), y0 = x0, x1(static_cast<size_t>(count) + 1, -1),
        y1 = x1;
    b.area.assign(static_cast<size_t>(count) + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* row = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x) {
            const auto l = static_cast<size_t>(row[x]);
            if (!l)
                continue;
            x0[l] = std::min(x0[l], x);
            x1[l] = std::max(x1[l], x);
            y0[l] = std::min(y0[l], y);
            y1[l] = std::max(y1[l], y);
            ++b.area[l];
        }
    }
    b.box.resize(static_cast<size_t>(count) + 1);
    for (size_t l = 1; l < b.box.size(); ++l)
        if (x1[l] >= 0)
            b.box[l] = cv::Rect(x0[l], y0[l], x1[l] - x0[l] + 1, y1[l] - y0[l] + 1);
    return b;
}

// The highest label of a CV_32S label image (0 when it has none).
int max_label(const cv::Mat1i& labels) {
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    return std::max(0, static_cast<int>(hi));
}

// The smallest cap's area, in pixels of `raster`.
int min_cap_px(const Raster& raster, const SegmentConfig& config) {
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    return std::max(1, static_cast<int>(std::lround(config.min_cap_area_mm2 / (mm_per_px * mm_per_px))));
}

// The part `box` of `raster`, as a raster of its own.
Raster sub_raster(const Raster& raster, const cv::Rect& box) {
    Raster r = raster;
    r.x0_mm += box.x * raster.mm_per_px_x;
    r.y0_mm += box.y * raster.mm_per_px_y;
    r.width = box.width;
    r.height = box.height;
    return r;
}

// Per label: keep the largest 8-connected piece, fill its holes, drop it if
// under `min_px`. Returns the surviving count after compaction.
int clean_labels(cv::Mat1i& labels, int min_px) {
    const int count = max_label(labels);
    if (count <= 0)
        return 0;
    const LabelBoxes boxes = label_boxes(labels, count);
    for (int l = 1; l <= count; ++l) {
        const cv::Rect box = boxes.box[static_cast<size_t>(l)];
        if (box.empty())
            continue;
        // One pixel of margin so the outside is connected around the piece.
        const cv::Rect outer = (box + cv::Size(2, 2) - cv::Point(1, 1)) & cv::Rect(0, 0, labels.cols, labels.rows);
        cv::Mat1i roi = labels(outer);
        cv::Mat1b mine = roi == l;
        cv::Mat1i cc;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(mine, cc, stats, centroids, 8, CV_32S);
        int best = 0, best_area = 0;
        for (int k = 1; k < n; ++k)
            if (stats.at<int>(k, cv::CC_STAT_AREA) > best_area) {
                best_area = stats.at<int>(k, cv::CC_STAT_AREA);
                best = k;
            }
        const bool keep = best_area >= min_px;
        // Holes: free pixels of the box not connected to its border.
        cv::Mat1b piece = cc == best;
        cv::Mat1b outside = piece == 0;
        cv::Mat1b padded;
        cv::copyMakeBorder(outside, padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, 255);
        cv::floodFill(padded, cv::Point(0, 0), 0);
        const cv::Mat1b holes = padded(cv::Rect(1, 1, outside.cols, outside.rows));
        for (int y = 0; y < roi.rows; ++y)
            for (int x = 0; x < roi.cols; ++x) {
                int& v = roi(y, x);
                if (v == l && (!keep || !piece(y, x)))
                    v = 0;
                else if (keep && v == 0 && holes(y, x))
                    v = l;
            }
    }
    return compact_labels(labels);
}

void check_inputs(const cv::Mat& rgb, const cv::Mat& height) {
    if (!rgb.empty() && rgb.type() != CV_8UC3)
        throw std::invalid_argument("segment: mosaic RGB must be CV_8UC3");
    if (!height.empty() && height.type() != CV_32FC1)
        throw std::invalid_argument("segment: mosaic height must be CV_32FC1");
    if (rgb.size() != height.size())
        throw std::invalid_argument("segment: mosaic RGB and height differ in size");
}

} // namespace

const char* to_string(SegmentMethod method) {
    return method == SegmentMethod::RdGuideNet ? "rd-guidenet" : "watershed";
}

// --- preprocessing (paper Sec. 2.3.1) ------------------------------------------

Preprocessed preprocess(const cv::Mat& rgb, const cv::Mat& height_mm, const SegmentConfig& config,
                        std::vector<std::string>* warnings) {
    check_inputs(rgb, height_mm);
    Preprocessed pre;
    const cv::Size size = rgb.size();
    pre.height = cv::Mat1f::zeros(size);
    pre.valid = cv::Mat1b::zeros(size);
    pre.otsu = cv::Mat1b::zeros(size);
    pre.casing_plane = cv::Vec3d(0, 0, 0);
    if (size.area() == 0)
        return pre;
    auto warn = [&](std::string text) {
        if (warnings)
            warnings->push_back(std::move(text));
    };
    cv::cvtColor(rgb, pre.gray, cv::COLOR_BGR2GRAY);
    for (int y = 0; y < size.height; ++y) {
        const float* h = height_mm.ptr<float>(y);
        uint8_t* v = pre.valid.ptr<uint8_t>(y);
        for (int x = 0; x < size.width; ++x)
            v[x] = std::isfinite(h[x]) ? 255 : 0;
    }
    const int valid_px = cv::countNonZero(pre.valid);
    if (valid_px == 0)
        warn("the mosaic has no depth at all: no cap can be told from the casing");

    // Otsu over the whole mosaic's luminance, as the paper does.
    double lo = 0, hi = 0;
    cv::minMaxLoc(pre.gray, &lo, &hi);
    if (hi - lo >= 8.0)
        pre.otsu_threshold = cv::threshold(pre.gray, pre.otsu, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    else
        warn("the mosaic has no contrast (luminance " + std::to_string(static_cast<int>(lo)) + ".." +
             std::to_string(static_cast<int>(hi)) + "): no foreground");

    // The casing plane: background pixels near the casing's median level,
    // fitted by least squares (a tilted rail or camera shows as a slope).
    // Every 3rd pixel each way is plenty for three parameters.
    constexpr int kStep = 3;
    std::vector<float> bg;
    for (int y = 0; y < size.height; y += kStep) {
        const float* h = height_mm.ptr<float>(y);
        const uint8_t* v = pre.valid.ptr<uint8_t>(y);
        const uint8_t* o = pre.otsu.ptr<uint8_t>(y);
        for (int x = 0; x < size.width; x += kStep)
            if (v[x] && !o[x])
                bg.push_back(h[x]);
    }
    const double level = median_of(bg);
    // Least squares, then twice more on the pixels near the last fit: the
    // background also holds shaded cap sides, clumps and rims, which would
    // lift a single fit by millimetres.
    cv::Vec3d plane(level, 0, 0);
    double band = config.casing_band_mm;
    bool fitted = false;
    for (int pass = 0; pass < 3; ++pass, band = 3.0) {
        double n = 0, sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0, sh = 0, sxh = 0, syh = 0;
        for (int y = 0; y < size.height; y += kStep) {
            const float* hr = height_mm.ptr<float>(y);
            const uint8_t* v = pre.valid.ptr<uint8_t>(y);
            const uint8_t* o = pre.otsu.ptr<uint8_t>(y);
            const double row_level = plane[0] + plane[2] * y;
            for (int x = 0; x < size.width; x += kStep) {
                const double h = hr[x];
                if (!v[x] || o[x] || std::abs(h - (row_level + plane[1] * x)) > band)
                    continue;
                n += 1;
                sx += x;
                sy += y;
                sxx += double(x) * x;
                sxy += double(x) * y;
                syy += double(y) * y;
                sh += h;
                sxh += x * h;
                syh += y * h;
            }
        }
        const cv::Matx33d ata(n, sx, sy, sx, sxx, sxy, sy, sxy, syy);
        if (n < 50 || cv::determinant(ata) <= 1e-9)
            break;
        cv::solve(ata, cv::Vec3d(sh, sxh, syh), plane, cv::DECOMP_CHOLESKY);
        pre.casing_samples = static_cast<int>(n);
        fitted = true;
    }
    if (fitted) {
        pre.casing_plane = plane;
    } else if (valid_px > 0) {
        pre.casing_plane = cv::Vec3d(level, 0, 0);
        warn("too little casing is visible to fit its plane; heights are taken above the median background");
    }

    // Heights above the plane. Background pixels take the plane's level (the
    // paper's homogenisation); unknown pixels inside the foreground take the
    // mean of known neighbours within 2 px, and stay 0 where none are near.
    const cv::Vec3d p = pre.casing_plane;
    for (int y = 0; y < size.height; ++y) {
        const float* h = height_mm.ptr<float>(y);
        const uint8_t* v = pre.valid.ptr<uint8_t>(y);
        float* out = pre.height.ptr<float>(y);
        const double row_level = p[0] + p[2] * y;
        for (int x = 0; x < size.width; ++x)
            if (v[x])
                out[x] = static_cast<float>(h[x] - (row_level + p[1] * x));
    }
    for (int y = 0; y < size.height; ++y)
        for (int x = 0; x < size.width; ++x) {
            if (pre.valid(y, x) || !pre.otsu(y, x))
                continue;
            double sum = 0;
            int count = 0;
            for (int dy = -2; dy <= 2; ++dy)
                for (int dx = -2; dx <= 2; ++dx) {
                    const int qx = x + dx, qy = y + dy;
                    if (qx >= 0 && qy >= 0 && qx < size.width && qy < size.height && pre.valid(qy, qx)) {
                        sum += pre.height(qy, qx);
                        ++count;
                    }
                }
            if (count)
                pre.height(y, x) = static_cast<float>(sum / count);
        }

    // Luminance of the casing and of what stands tall, for our colour test.
    std::vector<float> casing_gray, tall_gray;
    for (int y = 0; y < size.height; y += kStep)
        for (int x = 0; x < size.width; x += kStep) {
            if (!pre.valid(y, x))
                continue;
            const float h = pre.height(y, x);
            if (std::abs(h) < 2.0f)
                casing_gray.push_back(pre.gray(y, x));
            else if (h > 8.0f && h < 200.0f)
                tall_gray.push_back(pre.gray(y, x));
        }
    pre.casing_gray = casing_gray.empty() ? pre.otsu_threshold : median_of(casing_gray);
    pre.cap_gray = tall_gray.empty() ? 255.0 : median_of(tall_gray);
    return pre;
}

// --- RD-GuideNet markers (paper Sec. 2.3.2) -------------------------------------

std::vector<cv::Point> depth_peak_markers(const cv::Mat1f& height, const cv::Mat1b& foreground, double mm_per_px,
                                          const SegmentConfig& config) {
    std::vector<cv::Point> markers;
    if (height.empty())
        return markers;
    // Gaussian-weighted window with a stride: a blur sampled every `stride` px.
    const int window = odd_at_least_3(config.peak_window_mm / mm_per_px);
    const int stride = std::max(1, static_cast<int>(std::lround(config.peak_stride_mm / mm_per_px)));
    cv::Mat1f blurred;
    cv::GaussianBlur(height, blurred, cv::Size(window, window), 0.0);
    const int gw = (height.cols + stride - 1) / stride, gh = (height.rows + stride - 1) / stride;
    cv::Mat1f response(gh, gw);
    cv::Mat1b cell_fg(gh, gw);
    for (int j = 0; j < gh; ++j)
        for (int i = 0; i < gw; ++i) {
            const int y = std::min(height.rows - 1, j * stride), x = std::min(height.cols - 1, i * stride);
            response(j, i) = foreground(y, x) ? blurred(y, x) : 0.0f;
            cell_fg(j, i) = foreground(y, x);
        }
    // Bilateral smoothing keeps the steps at cap edges while calming the tops.
    cv::Mat1f smoothed;
    cv::bilateralFilter(response, smoothed, 5, 2.0, 2.0);

    // High-elevation regions: cells that stand above the mean response of
    // a window as wide as the largest cap. (The paper leaves the threshold
    // open; a global one, Otsu's included, keeps only the tallest caps and
    // joins touching ones, whose crease lies above it.)
    double hi = 0;
    cv::minMaxLoc(smoothed, nullptr, &hi);
    if (hi <= 0.0)
        return markers;
    const int cap_cells = odd_at_least_3(0.5 * config.max_cap_diameter_mm / mm_per_px / stride);
    cv::Mat1f local_mean;
    cv::boxFilter(smoothed, local_mean, CV_32F, cv::Size(cap_cells, cap_cells), cv::Point(-1, -1), true,
                  cv::BORDER_REPLICATE);
    // ... and above the casing: a lime speck is bright but not a cap.
    cv::Mat1b high = (smoothed > local_mean) & (smoothed > config.min_cap_edge_mm) & (cell_fg > 0);
    cv::Mat1i cc;
    const int n = cv::connectedComponents(high, cc, 8, CV_32S);
    std::vector<float> best(static_cast<size_t>(n), -1e9f);
    std::vector<cv::Point> at(static_cast<size_t>(n));
    for (int j = 0; j < gh; ++j)
        for (int i = 0; i < gw; ++i) {
            const auto c = static_cast<size_t>(cc(j, i));
            if (c && smoothed(j, i) > best[c]) {
                best[c] = smoothed(j, i);
                at[c] = {i, j};
            }
        }
    // The highest pixel of each region, on the full raster.
    struct Peak {
        cv::Point p;
        float h;
    };
    std::vector<Peak> peaks;
    for (size_t c = 1; c < static_cast<size_t>(n); ++c) {
        const cv::Rect cell(at[c].x * stride - stride / 2, at[c].y * stride - stride / 2, stride + 1, stride + 1);
        const cv::Rect r = cell & cv::Rect(0, 0, height.cols, height.rows);
        cv::Point local;
        double top = 0;
        cv::minMaxLoc(blurred(r), nullptr, &top, nullptr, &local);
        peaks.push_back({r.tl() + local, static_cast<float>(top)});
    }
    // Proximity filter: the higher of two markers closer than the separation wins.
    std::sort(peaks.begin(), peaks.end(), [](const Peak& a, const Peak& b) { return a.h > b.h; });
    const double sep2 = std::pow(config.min_marker_separation_mm / mm_per_px, 2);
    for (const Peak& pk : peaks) {
        bool near = false;
        for (const cv::Point& m : markers) {
            const cv::Point d = m - pk.p;
            near |= d.x * d.x + d.y * d.y < sep2;
        }
        if (!near)
            markers.push_back(pk.p);
    }
    return markers;
}

// --- radial gradient boundary (paper Eq. 5, Fig. 7) -----------------------------

namespace {

// Chebyshev distance: ring index of an offset.
int ring_of(int dx, int dy) { return std::max(std::abs(dx), std::abs(dy)); }

// The outward gradient of pixel (x, y) on ring r of `patch` (centre c): the
// mean over its 8 neighbours on ring r+1 of D(p) - D(q), floored at 0.
double outward_gradient(const cv::Mat1f& patch, cv::Point c, int x, int y) {
    const int r = ring_of(x - c.x, y - c.y);
    double sum = 0;
    int count = 0;
    for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
            const int qx = x + dx, qy = y + dy;
            if ((dx == 0 && dy == 0) || qx < 0 || qy < 0 || qx >= patch.cols || qy >= patch.rows)
                continue;
            if (ring_of(qx - c.x, qy - c.y) != r + 1)
                continue;
            sum += patch(y, x) - patch(qy, qx);
            ++count;
        }
    return count ? std::max(0.0, sum / count) : 0.0;
}

// Min-max normalised patch of `height` around `centre` (outside the raster: 0).
cv::Mat1f normalised_patch(const cv::Mat1f& height, cv::Point centre, int radius) {
    const int side = 2 * radius + 1;
    cv::Mat1f patch = cv::Mat1f::zeros(side, side);
    const cv::Rect want(centre.x - radius, centre.y - radius, side, side);
    const cv::Rect have = want & cv::Rect(0, 0, height.cols, height.rows);
    if (have.empty())
        return patch;
    height(have).copyTo(patch(have - want.tl()));
    double lo = 0, hi = 0;
    cv::minMaxLoc(patch, &lo, &hi);
    if (hi - lo > 1e-6)
        patch = (patch - lo) / (hi - lo);
    return patch;
}

} // namespace

std::vector<double> ring_gradient_profile(const cv::Mat1f& patch) {
    const int radius = std::min(patch.cols, patch.rows) / 2;
    const cv::Point c(patch.cols / 2, patch.rows / 2);
    std::vector<double> g(static_cast<size_t>(std::max(radius, 1)), 0.0);
    for (int r = 1; r < radius; ++r) {
        double sum = 0;
        int count = 0;
        for (int y = c.y - r; y <= c.y + r; ++y)
            for (int x = c.x - r; x <= c.x + r; ++x) {
                if (ring_of(x - c.x, y - c.y) != r)
                    continue;
                sum += outward_gradient(patch, c, x, y);
                ++count;
            }
        g[static_cast<size_t>(r)] = count ? sum / count : 0.0;
    }
    return g;
}

std::vector<RayBoundary> radial_boundary(const cv::Mat1f& height, cv::Point marker, int radius_px, int directions,
                                         double rise_mm) {
    std::vector<RayBoundary> rays(static_cast<size_t>(std::max(directions, 0)));
    if (height.empty() || radius_px < 2)
        return rays;
    const cv::Mat1f patch = normalised_patch(height, marker, radius_px);
    double lo = 0, hi = 0;
    {
        const cv::Rect want(marker.x - radius_px, marker.y - radius_px, 2 * radius_px + 1, 2 * radius_px + 1);
        const cv::Rect have = want & cv::Rect(0, 0, height.cols, height.rows);
        if (!have.empty())
            cv::minMaxLoc(height(have), &lo, &hi);
    }
    const double span_mm = std::max(hi - lo, 1e-6);
    const cv::Point c(radius_px, radius_px);
    // Ring G(r) of Eq. 5 is the fallback for rays that find no descent.
    const std::vector<double> ring_g = ring_gradient_profile(patch);
    const double ring_best = static_cast<double>(std::max_element(ring_g.begin(), ring_g.end()) - ring_g.begin());

    for (int k = 0; k < directions; ++k) {
        RayBoundary& ray = rays[static_cast<size_t>(k)];
        ray.angle_rad = 2.0 * kPi * k / directions;
        const double dx = std::cos(ray.angle_rad), dy = std::sin(ray.angle_rad);
        const double to_ring = 1.0 / std::max(std::abs(dx), std::abs(dy)); // unit ring step along the ray
        std::vector<double> g(static_cast<size_t>(radius_px), 0.0), d(static_cast<size_t>(radius_px), 0.0);
        int last = 0;
        double start = -1.0, lowest = 1e9;
        for (int r = 1; r < radius_px; ++r) {
            const int x = c.x + static_cast<int>(std::lround(r * dx * to_ring));
            const int y = c.y + static_cast<int>(std::lround(r * dy * to_ring));
            d[static_cast<size_t>(r)] = patch(y, x);
            g[static_cast<size_t>(r)] = outward_gradient(patch, c, x, y);
            last = r;
            if (start < 0)
                start = patch(y, x);
            lowest = std::min(lowest, static_cast<double>(patch(y, x)));
            // Fig. 7: past the descent the depth rises again: a touching
            // neighbour. (Near the marker the ray may climb to the true top
            // first; that is not a neighbour.)
            const bool descended = (start - lowest) * span_mm > 2.0 * rise_mm;
            if (descended && (patch(y, x) - lowest) * span_mm > rise_mm)
                break;
        }
        // Pass (a): the two steepest descents (local maxima of g) before the stop.
        double best = 0, second = 0;
        int best_r = 0, second_r = 0;
        for (int r = 1; r <= last; ++r) {
            const double v = g[static_cast<size_t>(r)];
            const double before = r > 1 ? g[static_cast<size_t>(r - 1)] : 0.0;
            const double after = r < last ? g[static_cast<size_t>(r + 1)] : 0.0;
            if (v <= 0.0 || v < before || v < after)
                continue;
            if (v > best) {
                second = best;
                second_r = best_r;
                best = v;
                best_r = r;
            } else if (v > second) {
                second = v;
                second_r = r;
            }
        }
        // The boundary lies between the last cap pixel and the first outside.
        const double r_px = best_r ? best_r + 0.5 : ring_best + 0.5;
        ray.radius_px = r_px * to_ring;
        ray.backup_px = second_r ? (second_r + 0.5) * to_ring : 0.0;
    }
    return rays;
}

std::vector<cv::Point2f> refine_boundary(const std::vector<RayBoundary>& rays, cv::Point marker, double deviation_px,
                                         int neighbours, double sigma) {
    const int n = static_cast<int>(rays.size());
    std::vector<double> radius(rays.size());
    for (size_t i = 0; i < rays.size(); ++i)
        radius[i] = rays[i].radius_px;
    // Pass (b): against the mean of the contour neighbours either side.
    std::vector<double> refined = radius;
    const int half = std::max(1, neighbours / 2);
    for (int i = 0; i < n; ++i) {
        double sum = 0;
        int count = 0;
        for (int k = -half; k <= half; ++k) {
            const double r = radius[static_cast<size_t>(((i + k) % n + n) % n)];
            if (k != 0 && r > 0) {
                sum += r;
                ++count;
            }
        }
        if (!count)
            continue;
        const double mean = sum / count;
        auto& r = refined[static_cast<size_t>(i)];
        if (std::abs(r - mean) > deviation_px) {
            const double b = rays[static_cast<size_t>(i)].backup_px;
            r = b > 0 && std::abs(b - mean) <= deviation_px ? b : 0.0;
        }
    }
    std::vector<cv::Point2f> points;
    for (int i = 0; i < n; ++i) {
        const double r = refined[static_cast<size_t>(i)];
        if (r <= 0)
            continue;
        const double a = rays[static_cast<size_t>(i)].angle_rad;
        points.emplace_back(static_cast<float>(marker.x + r * std::cos(a)), static_cast<float>(marker.y + r * std::sin(a)));
    }
    if (points.size() < 3)
        return points;
    // Pass (c): radii about the centroid beyond `sigma` SDs are outliers.
    cv::Point2f centroid(0, 0);
    for (const auto& p : points)
        centroid += p * (1.0f / static_cast<float>(points.size()));
    std::vector<double> dist;
    for (const auto& p : points)
        dist.push_back(cv::norm(p - centroid));
    const double mean = std::accumulate(dist.begin(), dist.end(), 0.0) / static_cast<double>(dist.size());
    double var = 0;
    for (const double d : dist)
        var += (d - mean) * (d - mean);
    const double sd = std::sqrt(var / static_cast<double>(dist.size()));
    std::vector<cv::Point2f> kept;
    for (size_t i = 0; i < points.size(); ++i)
        if (std::abs(dist[i] - mean) <= sigma * sd + 1e-9)
            kept.push_back(points[i]);
    return kept;
}

// --- overlap resolution (paper Sec. 2.4) ----------------------------------------

cv::Mat resolve_overlaps(const std::vector<InstanceMask>& masks, cv::Size size, const cv::Mat1f& smoothed_height,
                         int speck_px) {
    cv::Mat1i labels = cv::Mat1i::zeros(size);
    if (size.area() == 0 || masks.empty())
        return labels;
    cv::Mat1b count = cv::Mat1b::zeros(size);
    const cv::Rect all(0, 0, size.width, size.height);
    for (size_t i = 0; i < masks.size(); ++i) {
        const cv::Rect box = masks[i].box & all;
        for (int y = box.y; y < box.y + box.height; ++y)
            for (int x = box.x; x < box.x + box.width; ++x)
                if (masks[i].mask(y - masks[i].box.y, x - masks[i].box.x)) {
                    count(y, x) = static_cast<uint8_t>(std::min(255, count(y, x) + 1));
                    labels(y, x) = static_cast<int>(i) + 1;
                }
    }
    // Pixels claimed once keep their label; the overlap starts free.
    cv::Mat1b overlap = count > 1;
    labels.setTo(0, overlap);
    const auto claims = [&](int index, int label) {
        const InstanceMask& m = masks[static_cast<size_t>(label - 1)];
        const cv::Point p(index % size.width, index / size.width);
        return m.box.contains(p) && m.mask(p.y - m.box.y, p.x - m.box.x) != 0;
    };
    // The Sobel ridge map of the smoothed depth: basins meet on its ridges.
    cv::Mat1f gx, gy, ridge;
    cv::Sobel(smoothed_height, gx, CV_32F, 1, 0, 3);
    cv::Sobel(smoothed_height, gy, CV_32F, 0, 1, 3);
    cv::magnitude(gx, gy, ridge);
    PriorityFlood flood(ridge, 0.05f);
    flood.run(labels, [&](int q, int l) { return overlap.ptr<uint8_t>(0)[q] && claims(q, l); },
              [](int, int, int, int) {});
    // Overlap no claimant reached (an instance wholly inside another): the last claimant.
    for (size_t i = 0; i < masks.size(); ++i) {
        const cv::Rect box = masks[i].box & all;
        for (int y = box.y; y < box.y + box.height; ++y)
            for (int x = box.x; x < box.x + box.width; ++x)
                if (overlap(y, x) && labels(y, x) == 0 && masks[i].mask(y - masks[i].box.y, x - masks[i].box.x))
                    labels(y, x) = -static_cast<int>(i) - 1;
    }
    labels = cv::abs(labels);
    clean_labels(labels, speck_px);
    return labels;
}

// --- our method --------------------------------------------------------------

namespace {

// structure_mask's level test over one row: whether the surface at each
// column is a tall level ridge along x (lx) and along y (ly). The surface
// falls away from a rim on at least one side (a cap may stand beside it on
// the other); a line along the valleys of a pack of caps is level too, but
// caps rise on both sides. The rows come from a copy with a replicated
// border of `side` (so no neighbour needs clamping) and do not alias the
// outputs (__restrict, a GCC and Clang extension): without both, GCC does
// not vectorise this loop (measured: it was 9.5 ms of a dense mosaic's
// segmentation).
void level_row(const float* __restrict row, const float* __restrict up2, const float* __restrict down2,
               const float* __restrict up_side, const float* __restrict down_side, int w, int side, float tall,
               float level, uint8_t* __restrict lx, uint8_t* __restrict ly) {
    for (int x = 0; x < w; ++x) {
        const float v = row[x];
        const bool is_tall = v > tall;
        const bool ridge_x = (up_side[x] - v < level) | (down_side[x] - v < level);
        const bool ridge_y = (row[x - side] - v < level) | (row[x + side] - v < level);
        const bool flat_x = (std::abs(row[x - 2] - v) < level) & (std::abs(row[x + 2] - v) < level);
        const bool flat_y = (std::abs(up2[x] - v) < level) & (std::abs(down2[x] - v) < level);
        lx[x] = (is_tall & ridge_x & flat_x) ? 255 : 0;
        ly[x] = (is_tall & ridge_y & flat_y) ? 255 : 0;
    }
}

} // namespace

cv::Mat1b structure_mask(const cv::Mat1f& raw_height, double mm_per_px, const SegmentConfig& config) {
    cv::Mat1b structure = cv::Mat1b::zeros(raw_height.size());
    if (raw_height.empty())
        return structure;
    // Level is judged on smoothed heights: stereo noise of a few tenths of
    // a millimetre per pixel would break every run.
    // Below the casing (the floor beside a bin) counts as casing, or the
    // blur would drag a rim's top down toward the floor 300 mm below.
    cv::Mat1f height = cv::max(raw_height, 0.0f);
    const int box = odd_at_least_3(5.0 / mm_per_px); // a 5 mm box: about a Gaussian of 1.5 mm
    cv::blur(height, height, cv::Size(box, box));
    // Rims and walls are long and level; a row of caps rises and falls.
    // A pixel is level along x (or y) when the height 2 px either side
    // differs by less than the level step; runs of tall level pixels longer
    // than any cap are structure.
    const int run = std::max(3, static_cast<int>(std::lround(config.structure_run_mm / mm_per_px)));
    const auto level = static_cast<float>(config.structure_level_mm);
    const auto tall = static_cast<float>(config.min_cap_edge_mm);
    const int w = height.cols, h = height.rows;
    const int side = std::max(2, static_cast<int>(std::lround(6.0 / mm_per_px)));
    cv::Mat1b level_x(height.size()), level_y(height.size());
    cv::Mat1f padded; // replicated border: the neighbour of a border pixel is itself, as clamping would give
    cv::copyMakeBorder(height, padded, side, side, side, side, cv::BORDER_REPLICATE);
    const auto at = [&](int y) { return padded.ptr<float>(y + side) + side; };
    for (int y = 0; y < h; ++y)
        level_row(at(y), at(y - 2), at(y + 2), at(y - side), at(y + side), w, side, tall, level,
                  level_x.ptr<uint8_t>(y), level_y.ptr<uint8_t>(y));
    // Runs of `run` or more, whose height stays within `span` over their
    // whole length (a rim does; a line through a pack of caps only stays
    // locally level): an opening by a line with a height condition, one
    // pass per row and column (cv::morphologyEx costs O(run) per pixel).
    const float span = 4.0f * level;
    auto accept = [&](int start, int end, auto&& height_at, auto&& mark) {
        if (end - start < run)
            return;
        float lo = 1e9f, hi = -1e9f;
        for (int k = start; k < end; ++k) {
            lo = std::min(lo, height_at(k));
            hi = std::max(hi, height_at(k));
        }
        if (hi - lo < span)
            for (int k = start; k < end; ++k)
                mark(k);
    };
    for (int y = 0; y < h; ++y) {
        const uint8_t* row = level_x.ptr<uint8_t>(y);
        for (int x = 0; x < w;) {
            if (!row[x]) {
                ++x;
                continue;
            }
            int end = x;
            while (end < w && row[end])
                ++end;
            accept(x, end, [&](int k) { return height(y, k); }, [&](int k) { structure(y, k) = 255; });
            x = end;
        }
    }
    std::vector<int> run_start(static_cast<size_t>(w), -1);
    for (int y = 0; y <= h; ++y)
        for (int x = 0; x < w; ++x) {
            const bool on = y < h && level_y(y, x);
            int& start = run_start[static_cast<size_t>(x)];
            if (on && start < 0)
                start = y;
            if (!on && start >= 0) {
                accept(start, y, [&](int k) { return height(k, x); }, [&](int k) { structure(k, x) = 255; });
                start = -1;
            }
        }
    if (cv::countNonZero(structure) == 0)
        return structure;
    // The whole of a rim: the tall surface at the runs' own level that is
    // connected to them (its corners and broken stretches are not long
    // runs). A cap beside a rim stays apart: its edge stands lower.
    std::vector<float> levels;
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            if (structure(y, x))
                levels.push_back(height(y, x));
    const float rim_level = static_cast<float>(median_of(levels));
    const float band = 3.0f * level + 1.0f;
    // Grown no farther than a rim is wide, so it cannot creep along the
    // sides of caps that happen to stand as tall.
    const int reach = std::max(1, static_cast<int>(std::lround(config.structure_reach_mm / mm_per_px)));
    std::vector<std::pair<int, int>> queue; // pixel, steps from a run
    for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x)
            if (structure(y, x))
                queue.emplace_back(y * w + x, 0);
    const float* hp = height.ptr<float>(0);
    uint8_t* sp = structure.ptr<uint8_t>(0);
    for (size_t k = 0; k < queue.size(); ++k) {
        const auto [i, steps] = queue[k];
        if (steps >= reach)
            continue;
        const int x = i % w, y = i / w;
        for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) {
                const int qx = x + dx, qy = y + dy;
                if (qx < 0 || qy < 0 || qx >= w || qy >= h)
                    continue;
                const int q = qy * w + qx;
                if (!sp[q] && std::abs(hp[q] - rim_level) < band) {
                    sp[q] = 255;
                    queue.emplace_back(q, steps + 1);
                }
            }
    }
    // Its walls: a couple of millimetres either side.
    const int grow = odd_at_least_3(4.0 / mm_per_px);
    cv::dilate(structure, structure, cv::getStructuringElement(cv::MORPH_RECT, {grow, grow}));
    return structure;
}

cv::Mat1b cap_foreground(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                         const StageHook& hook) {
    cv::Mat1b fg = cv::Mat1b::zeros(pre.height.size());
    if (pre.height.empty())
        return fg;
    const double gray_min = pre.casing_gray + config.cap_colour_share * (pre.cap_gray - pre.casing_gray);
    const auto edge = static_cast<float>(config.min_cap_edge_mm);
    for (int y = 0; y < fg.rows; ++y)
        for (int x = 0; x < fg.cols; ++x)
            fg(y, x) = pre.height(y, x) > edge && pre.gray(y, x) > gray_min ? 255 : 0;
    const cv::Mat1b structure = structure_mask(pre.height, mm_per_px, config);
    if (hook)
        hook("structure");
    fg.setTo(0, structure);
    // Lone bright specks and one-pixel spurs are not caps.
    cv::morphologyEx(fg, fg, cv::MORPH_OPEN, cv::getStructuringElement(cv::MORPH_ELLIPSE, {3, 3}));
    // Small holes (a dark fleck, pixels without depth inside a cap) belong
    // to it; a larger one is casing enclosed by a ring of caps.
    cv::Mat1b outside;
    cv::copyMakeBorder(fg, outside, 1, 1, 1, 1, cv::BORDER_CONSTANT, 0);
    cv::floodFill(outside, cv::Point(0, 0), 255);
    const cv::Mat1b holes = ~outside(cv::Rect(1, 1, fg.cols, fg.rows));
    if (cv::countNonZero(holes) > 0) {
        cv::Mat1i cc;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(holes, cc, stats, centroids, 4, CV_32S);
        const double max_hole_px = config.max_hole_mm2 / (mm_per_px * mm_per_px);
        for (int y = 0; y < fg.rows; ++y)
            for (int x = 0; x < fg.cols; ++x)
                if (const int c = cc(y, x); c > 0 && c < n && stats.at<int>(c, cv::CC_STAT_AREA) <= max_hole_px)
                    fg(y, x) = 255;
    }
    return fg;
}

cv::Mat flood_instances(const cv::Mat1f& height, const cv::Mat1b& mask, const SegmentConfig& config, int* markers) {
    cv::Mat1i labels = cv::Mat1i::zeros(height.size());
    if (markers)
        *markers = 0;
    if (height.empty())
        return labels;
    // Every local maximum inside the mask seeds a basin.
    cv::Mat1f dilated;
    // A 5x5 window: maxima closer than 2 px are one peak anyway (their
    // dynamic is nil), and fewer seeds mean fewer basins to merge.
    cv::dilate(height, dilated, cv::getStructuringElement(cv::MORPH_RECT, {5, 5}));
    int next = 0;
    std::vector<float> peak{0.0f};
    for (int y = 0; y < height.rows; ++y)
        for (int x = 0; x < height.cols; ++x)
            if (mask(y, x) && height(y, x) >= dilated(y, x)) {
                labels(y, x) = ++next;
                peak.push_back(height(y, x));
            }
    if (!next)
        return labels;
    // Flood from the tops down; where two basins meet, remember the highest
    // meeting level (the saddle).
    cv::Mat1f cost = -height;
    std::unordered_map<uint64_t, float> saddle;
    PriorityFlood flood(cost, 0.05f);
    const float* h = height.ptr<float>(0);
    flood.run(
        labels, [&](int q, int) { return mask.ptr<uint8_t>(0)[q] != 0; },
        [&](int p, int q, int a, int b) {
            const uint64_t key = a < b ? (uint64_t(a) << 32 | uint32_t(b)) : (uint64_t(b) << 32 | uint32_t(a));
            const float s = std::min(h[p], h[q]);
            auto [it, fresh] = saddle.try_emplace(key, s);
            if (!fresh)
                it->second = std::max(it->second, s);
        });
    // h-maxima by a merge tree: in falling saddle order, a basin whose peak
    // stands less than the dynamic above the saddle joins its neighbour.
    std::vector<std::pair<float, uint64_t>> order;
    order.reserve(saddle.size());
    for (const auto& [key, s] : saddle)
        order.emplace_back(s, key);
    std::sort(order.begin(), order.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
    UnionFind uf(next + 1);
    for (const auto& [s, key] : order) {
        const int a = uf.find(static_cast<int>(key >> 32)), b = uf.find(static_cast<int>(key & 0xffffffffu));
        if (a == b)
            continue;
        if (std::min(peak[static_cast<size_t>(a)], peak[static_cast<size_t>(b)]) - s < config.min_dynamic_mm) {
            const int keep = peak[static_cast<size_t>(a)] >= peak[static_cast<size_t>(b)] ? a : b;
            const int gone = keep == a ? b : a;
            uf.parent[static_cast<size_t>(gone)] = keep;
        }
    }
    // Second pass, by shape: of two basins whose dynamic is still modest,
    // a union that is one disc is one cap with a bump of depth noise on its
    // side; two touching caps leave a waist (lower solidity).
    if (config.shape_dynamic_mm > config.min_dynamic_mm) {
        std::vector<std::vector<int>> pixels(static_cast<size_t>(next) + 1);
        const int* lab = labels.ptr<int>(0);
        for (int i = 0, n = labels.rows * labels.cols; i < n; ++i)
            if (lab[i] > 0)
                pixels[static_cast<size_t>(uf.find(lab[i]))].push_back(i);
        const int w = labels.cols;
        auto solidity_of_union = [&](const std::vector<int>& a, const std::vector<int>& b) {
            int x0 = INT32_MAX, y0 = INT32_MAX, x1 = -1, y1 = -1;
            for (const auto* list : {&a, &b})
                for (const int i : *list) {
                    x0 = std::min(x0, i % w);
                    x1 = std::max(x1, i % w);
                    y0 = std::min(y0, i / w);
                    y1 = std::max(y1, i / w);
                }
            cv::Mat1b m = cv::Mat1b::zeros(y1 - y0 + 3, x1 - x0 + 3);
            for (const auto* list : {&a, &b})
                for (const int i : *list)
                    m(i / w - y0 + 1, i % w - x0 + 1) = 255;
            std::vector<std::vector<cv::Point>> contours;
            cv::findContours(m, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
            if (contours.size() != 1)
                return 0.0; // not even connected as one piece
            std::vector<cv::Point> hull;
            cv::convexHull(contours[0], hull);
            const double hull_area = cv::contourArea(hull);
            return hull_area > 0 ? cv::contourArea(contours[0]) / hull_area : 0.0;
        };
        for (const auto& [s, key] : order) {
            const int a = uf.find(static_cast<int>(key >> 32)), b = uf.find(static_cast<int>(key & 0xffffffffu));
            if (a == b)
                continue;
            const auto ua = static_cast<size_t>(a), ub = static_cast<size_t>(b);
            if (std::min(peak[ua], peak[ub]) - s >= config.shape_dynamic_mm)
                continue;
            if (solidity_of_union(pixels[ua], pixels[ub]) < config.merge_solidity)
                continue;
            const size_t keep = peak[ua] >= peak[ub] ? ua : ub, gone = keep == ua ? ub : ua;
            uf.parent[gone] = static_cast<int>(keep);
            pixels[keep].insert(pixels[keep].end(), pixels[gone].begin(), pixels[gone].end());
            pixels[gone].clear();
        }
    }
    std::vector<int> root(static_cast<size_t>(next) + 1, 0);
    for (int l = 1; l <= next; ++l)
        root[static_cast<size_t>(l)] = uf.find(l);
    const int count = compact_labels(labels, root);
    if (markers)
        *markers = count;
    return labels;
}

// --- measurements -------------------------------------------------------------

namespace {

// The farthest outer corner of the outline pixels in each sector around the
// cap centre. A sector no outline pixel falls in (a thin sliver of a cap
// seen at a steep angle) takes the mean of its neighbours, so the outline
// stays a closed star-shaped polygon.
std::vector<float> sector_radii(const std::vector<cv::Point>& outline, const CapMeasurement& m, const Raster& raster) {
    std::vector<float> r(static_cast<size_t>(kOutlineSectors), -1.0f);
    if (outline.empty())
        return {};
    const double sx = raster.mm_per_px_x, sy = raster.mm_per_px_y;
    for (const cv::Point& p : outline)
        for (const cv::Point2d corner : {cv::Point2d(p.x, p.y), cv::Point2d(p.x + 1, p.y), cv::Point2d(p.x, p.y + 1),
                                         cv::Point2d(p.x + 1, p.y + 1)}) {
            const double dx = raster.x0_mm + corner.x * sx - m.x_mm;
            const double dy = raster.y0_mm + corner.y * sy - m.y_mm;
            double a = std::atan2(dy, dx);
            if (a < 0)
                a += 2.0 * kPi;
            const int k = std::min(kOutlineSectors - 1, static_cast<int>(a / (2.0 * kPi) * kOutlineSectors));
            float& rk = r[static_cast<size_t>(k)];
            rk = std::max(rk, static_cast<float>(std::hypot(dx, dy)));
        }
    const std::vector<float> found = r;
    for (int k = 0; k < kOutlineSectors; ++k) {
        float& rk = r[static_cast<size_t>(k)];
        if (rk >= 0)
            continue;
        float sum = 0;
        int n = 0;
        for (int step = 1; step < kOutlineSectors && n == 0; ++step)
            for (const int j : {k - step, k + step}) {
                const float v = found[static_cast<size_t>((j + kOutlineSectors) % kOutlineSectors)];
                if (v >= 0) {
                    sum += v;
                    ++n;
                }
            }
        rk = n ? sum / static_cast<float>(n) : 0.0f;
    }
    return r;
}

} // namespace

namespace {

// The measurements of label `l` of `labels`, whose pixels lie in `box`
// (empty: none). Depends only on the label's own pixels and on which of
// their 4-neighbours are casing (0) or another cap (> 0).
CapMeasurement measure_one(const cv::Mat1i& labels, const cv::Mat1f& height, const Raster& raster, int l,
                           const cv::Rect& box) {
    CapMeasurement m;
    m.label = l;
    if (box.empty())
        return m;
    const double sx = raster.mm_per_px_x, sy = raster.mm_per_px_y;
    const cv::Rect all(0, 0, labels.cols, labels.rows);
    std::vector<float> heights, edge_heights;
    double cx = 0, cy = 0;
    // Outline points half way between an inside pixel and an outside
    // neighbour: the free ones (casing outside) trace the cap's true
    // edge; the ones against another cap are where it is hidden.
    std::vector<cv::Point2f> free_edge;
    std::vector<cv::Point> outline;
    int edge_total = 0, edge_hidden = 0;
    for (int y = box.y; y < box.y + box.height; ++y)
        for (int x = box.x; x < box.x + box.width; ++x) {
            if (labels(y, x) != l)
                continue;
            ++m.area_px;
            cx += x;
            cy += y;
            heights.push_back(height(y, x));
            const cv::Point nb[4] = {{x - 1, y}, {x + 1, y}, {x, y - 1}, {x, y + 1}};
            bool on_edge = false;
            for (const cv::Point& q : nb) {
                const int other = all.contains(q) ? labels(q.y, q.x) : 0;
                if (other == l)
                    continue;
                on_edge = true;
                ++edge_total;
                if (other > 0)
                    ++edge_hidden;
                else
                    free_edge.emplace_back(0.5f * static_cast<float>(x + q.x), 0.5f * static_cast<float>(y + q.y));
            }
            if (on_edge) {
                edge_heights.push_back(height(y, x));
                outline.emplace_back(x, y);
            }
        }
    cx /= m.area_px;
    cy /= m.area_px;
    m.centroid_x_mm = raster.x_of(cx);
    m.centroid_y_mm = raster.y_of(cy);
    m.area_mm2 = m.area_px * sx * sy;
    m.visible_diameter_mm = 2.0 * std::sqrt(m.area_mm2 / kPi);
    m.hidden_share = edge_total ? static_cast<double>(edge_hidden) / edge_total : 0.0;

    // Height: a robust top percentile, not the noisiest pixel.
    const auto top = heights.begin() + static_cast<std::ptrdiff_t>(0.97 * static_cast<double>(heights.size() - 1));
    std::nth_element(heights.begin(), top, heights.end());
    m.height_mm = *top;
    m.outline_height_mm = median_of(edge_heights);

    // Feret from the hull of the outline pixels (their outer corners:
    // a 1 px mask is 1 px wide, not 0).
    if (!outline.empty()) {
        std::vector<cv::Point> hull;
        cv::convexHull(outline, hull);
        double feret2 = 0;
        for (size_t i = 0; i < hull.size(); ++i)
            for (size_t j = i + 1; j < hull.size(); ++j) {
                const double dx = (hull[i].x - hull[j].x) * sx, dy = (hull[i].y - hull[j].y) * sy;
                feret2 = std::max(feret2, dx * dx + dy * dy);
            }
        m.feret_mm = std::sqrt(feret2) + 0.5 * (sx + sy);
    }
    // 4 pi A / P^2. The perimeter is the crack length (pixel sides
    // between inside and outside) times pi/4, which is unbiased for the
    // smooth convex outlines of caps (a digital disc's crack length is
    // 8r, its perimeter 2 pi r).
    const double perimeter_mm = 0.25 * kPi * edge_total * 0.5 * (sx + sy);
    m.circularity = perimeter_mm > 0 ? std::min(1.0, 4.0 * kPi * m.area_mm2 / (perimeter_mm * perimeter_mm)) : 0.0;

    // The whole cap: an ellipse through the free outline when the cap is
    // partly hidden and enough of its edge shows; else the visible disc.
    m.x_mm = m.centroid_x_mm;
    m.y_mm = m.centroid_y_mm;
    m.diameter_mm = m.visible_diameter_mm;
    if (m.hidden_share > 0.05 && free_edge.size() >= 12 && m.hidden_share < 0.6) {
        const cv::RotatedRect e = cv::fitEllipse(free_edge);
        const double a = 0.5 * e.size.width * sx, b = 0.5 * e.size.height * sy;
        const double d = 2.0 * std::sqrt(std::max(0.0, a * b));
        const double ratio = std::max(a, b) / std::max(1e-9, std::min(a, b));
        // Accept a plausible whole cap: larger than what shows, not wildly so.
        if (std::isfinite(d) && ratio < 1.6 && d >= m.visible_diameter_mm && d < 1.6 * m.visible_diameter_mm) {
            m.diameter_mm = d;
            m.x_mm = raster.x_of(e.center.x);
            m.y_mm = raster.y_of(e.center.y);
        }
    }
    m.flatness = m.diameter_mm > 0 ? m.height_mm / m.diameter_mm : 0.0;
    m.outline_radius_mm = sector_radii(outline, m, raster);
    return m;
}

// Measures `changed` labels of seg.labels (1..max) again, and every cap
// whose pixels touch `touched` (CV_8U, may be empty): those caps' outlines
// changed between casing and cap. New labels (above seg.caps.size()) are
// appended in order. The result equals measure_caps() of the whole image.
void remeasure(Segmentation& seg, const std::vector<int>& changed, const cv::Mat1b& touched, const Raster& raster) {
    const cv::Mat1i labels = seg.labels;
    const int count = max_label(labels);
    std::vector<char> redo(static_cast<size_t>(count) + 1, 0);
    for (const int l : changed)
        redo[static_cast<size_t>(l)] = 1;
    if (!touched.empty())
        for (int y = 0; y < labels.rows; ++y)
            for (int x = 0; x < labels.cols; ++x) {
                if (!touched(y, x))
                    continue;
                const cv::Point nb[4] = {{x - 1, y}, {x + 1, y}, {x, y - 1}, {x, y + 1}};
                for (const cv::Point& q : nb)
                    if (q.x >= 0 && q.y >= 0 && q.x < labels.cols && q.y < labels.rows)
                        redo[static_cast<size_t>(labels(q.y, q.x))] = 1;
            }
    const LabelBoxes boxes = label_boxes(labels, count);
    seg.caps.resize(static_cast<size_t>(count));
    for (int l = 1; l <= count; ++l)
        if (redo[static_cast<size_t>(l)] || seg.caps[static_cast<size_t>(l - 1)].label != l)
            seg.caps[static_cast<size_t>(l - 1)] = measure_one(labels, seg.height, raster, l, boxes.box[static_cast<size_t>(l)]);
}

} // namespace

std::vector<CapMeasurement> measure_caps(const cv::Mat& labels_in, const cv::Mat1f& height, const Raster& raster) {
    std::vector<CapMeasurement> caps;
    if (labels_in.empty())
        return caps;
    const cv::Mat1i labels = labels_in;
    const int count = max_label(labels);
    if (count <= 0)
        return caps;
    const LabelBoxes boxes = label_boxes(labels, count);
    caps.reserve(static_cast<size_t>(count));
    for (int l = 1; l <= count; ++l)
        caps.push_back(measure_one(labels, height, raster, l, boxes.box[static_cast<size_t>(l)]));
    return caps;
}

// --- the two methods -----------------------------------------------------------

namespace {

cv::Mat segment_rd_guidenet(const Preprocessed& pre, double mm_per_px, const SegmentConfig& config,
                            const StageHook& hook, Segmentation& out) {
    const cv::Size size = pre.height.size();
    // Sec. 2.3.1: every background pixel takes the background's level.
    cv::Mat1f height = cv::Mat1f::zeros(size);
    pre.height.copyTo(height, pre.otsu);
    const std::vector<cv::Point> markers = depth_peak_markers(height, pre.otsu, mm_per_px, config);
    out.markers = static_cast<int>(markers.size());
    if (hook)
        hook("markers");
    // The patch holds the largest cap (paper: 23x23 px at 0.925 px/mm).
    const int radius = std::max(2, static_cast<int>(std::lround(0.5 * config.max_cap_diameter_mm / mm_per_px)));
    std::vector<InstanceMask> masks;
    for (const cv::Point& m : markers) {
        const auto rays = radial_boundary(height, m, radius, config.boundary_directions, config.boundary_rise_mm);
        const auto points = refine_boundary(rays, m, config.refine_deviation_mm / mm_per_px, config.refine_neighbours,
                                            config.refine_sigma);
        if (points.size() < 3) {
            ++out.rejected;
            continue;
        }
        std::vector<cv::Point> hull;
        std::vector<cv::Point> ipoints;
        for (const auto& p : points)
            ipoints.emplace_back(static_cast<int>(std::lround(p.x)), static_cast<int>(std::lround(p.y)));
        cv::convexHull(ipoints, hull);
        const cv::Rect box = cv::boundingRect(hull) & cv::Rect(0, 0, size.width, size.height);
        if (box.empty()) {
            ++out.rejected;
            continue;
        }
        InstanceMask im{box, cv::Mat1b::zeros(box.size())};
        for (auto& p : hull)
            p -= box.tl();
        cv::fillConvexPoly(im.mask, hull, 255);
        // Restricted to the Otsu foreground.
        im.mask &= pre.otsu(box);
        masks.push_back(std::move(im));
    }
    if (hook)
        hook("boundaries");
    cv::Mat1f smoothed;
    cv::GaussianBlur(height, smoothed, cv::Size(5, 5), 0.0);
    const int speck_px = static_cast<int>(std::lround(config.speck_area_mm2 / (mm_per_px * mm_per_px)));
    cv::Mat labels = resolve_overlaps(masks, size, smoothed, std::max(1, speck_px));
    if (hook)
        hook("overlaps");
    return labels;
}

cv::Mat segment_watershed(const Preprocessed& pre, const Raster& raster, double mm_per_px,
                          const SegmentConfig& config, const StageHook& hook, Segmentation& out) {
    const cv::Mat1b fg = cap_foreground(pre, mm_per_px, config, hook);
    if (hook)
        hook("foreground");
    cv::Mat1f smoothed;
    const double sigma_px = config.smooth_sigma_mm / mm_per_px;
    cv::GaussianBlur(pre.height, smoothed, cv::Size(odd_at_least_3(4.0 * sigma_px), odd_at_least_3(4.0 * sigma_px)),
                     sigma_px);
    // The flood runs on height plus distance to the foreground's edge: a
    // cap's centre is both its top and its innermost point, so the sum keeps
    // one peak per cap where correlated depth noise puts bumps on its dome,
    // and both terms dip at the crease or waist between touching caps.
    if (config.edge_distance_weight > 0) {
        cv::Mat1f dist;
        cv::distanceTransform(fg, dist, cv::DIST_L2, cv::DIST_MASK_3); // a shaping term: 3x3 chamfer will do
        // Capped, so that inside a large patch of touching caps (no casing
        // near) the heights alone decide, not the patch's own centre.
        const double cap_px = config.edge_distance_cap_mm / mm_per_px;
        cv::min(dist, cap_px, dist);
        smoothed += dist * (config.edge_distance_weight * mm_per_px);
    }
    out.height = pre.height;
    out.flood_height = smoothed;
    out.foreground = fg;
    cv::Mat1i labels = flood_instances(smoothed, fg, config, &out.markers);
    if (hook)
        hook("flood");
    // Validation: specks, then shapes that are not domes. (The flood's
    // basins are connected by construction, and the foreground has no holes.)
    const int min_px = min_cap_px(raster, config);
    const int count = max_label(labels);
    std::vector<CapMeasurement> caps = measure_caps(labels, pre.height, raster);
    std::vector<int> keep(static_cast<size_t>(count) + 1, 0);
    for (int l = 1; l <= count; ++l) {
        CapMeasurement& c = caps[static_cast<size_t>(l - 1)];
        if (c.area_px < min_px) {
            out.rejected += c.area_px > 0;
            continue;
        }
        const bool dome = c.height_mm - c.outline_height_mm >= config.min_dome_mm;
        const bool round = c.feret_mm <= config.max_elongation * c.visible_diameter_mm;
        const bool sized = c.visible_diameter_mm <= 1.5 * config.max_cap_diameter_mm;
        if (dome && round && sized) {
            keep[static_cast<size_t>(l)] = l;
            c.label = static_cast<int>(out.caps.size()) + 1;
            out.caps.push_back(c);
        } else {
            ++out.rejected;
        }
    }
    // A rejected instance becomes casing, so the caps beside it are measured
    // again: their outline is free there now, not hidden.
    cv::Mat1b rejected_px(labels.size(), uint8_t{0});
    for (int y = 0; y < labels.rows; ++y)
        for (int x = 0; x < labels.cols; ++x)
            if (const int l = labels(y, x); l > 0 && keep[static_cast<size_t>(l)] == 0)
                rejected_px(y, x) = 255;
    compact_labels(labels, keep);
    out.labels = labels;
    remeasure(out, {}, rejected_px, raster);
    if (hook)
        hook("validate");
    return labels;
}

} // namespace

int split_by_previous(Segmentation& seg, const cv::Mat& previous_labels, const std::vector<char>& established,
                      const Raster& raster, const SegmentConfig& config) {
    if (previous_labels.empty() || seg.labels.empty() || previous_labels.size() != seg.labels.size() ||
        seg.flood_height.empty() || seg.caps.empty())
        return 0;
    cv::Mat1i labels = seg.labels;
    const cv::Mat1i prev = previous_labels;
    const int w = labels.cols, h = labels.rows;
    const int min_px = min_cap_px(raster, config);
    // Overlap of each instance with each previous one, and the previous areas.
    std::unordered_map<uint64_t, int> inter;
    std::unordered_map<int, int> prev_area;
    for (int y = 0; y < h; ++y) {
        const int* cr = labels.ptr<int>(y);
        const int* pr = prev.ptr<int>(y);
        for (int x = 0; x < w; ++x) {
            if (pr[x] > 0)
                ++prev_area[pr[x]];
            if (cr[x] > 0 && pr[x] > 0)
                ++inter[uint64_t(uint32_t(cr[x])) << 32 | uint32_t(pr[x])];
        }
    }
    // Instances that hold most of two or more previous caps.
    std::map<int, std::vector<int>> covered; // instance -> previous labels it holds
    for (const auto& [key, n] : inter) {
        const int cur = static_cast<int>(key >> 32), p = static_cast<int>(key & 0xffffffffu);
        const int pa = prev_area[p];
        if (pa >= min_px && 2 * n >= pa)
            covered[cur].push_back(p);
    }
    int next_label = static_cast<int>(seg.caps.size()) + 1;
    int splits = 0;
    std::vector<int> changed;
    const LabelBoxes boxes = label_boxes(labels, static_cast<int>(seg.caps.size()));
    for (auto& [cur, prevs] : covered) {
        if (prevs.size() < 2)
            continue;
        std::sort(prevs.begin(), prevs.end());
        const cv::Rect box = boxes.box[static_cast<size_t>(cur)];
        // Markers: each previous cap's pixels inside the instance, less a
        // one-pixel rim where it touched its neighbour.
        cv::Mat1i piece(box.size(), 0);
        for (size_t k = 0; k < prevs.size(); ++k) {
            cv::Mat1b m(box.size(), uint8_t{0});
            for (int y = 0; y < box.height; ++y)
                for (int x = 0; x < box.width; ++x)
                    m(y, x) = labels(box.y + y, box.x + x) == cur && prev(box.y + y, box.x + x) == prevs[k] ? 255 : 0;
            cv::Mat1b eroded;
            cv::erode(m, eroded, cv::Mat());
            if (cv::countNonZero(eroded) > 0)
                m = eroded;
            piece.setTo(static_cast<int>(k) + 1, m);
        }
        // Marker watershed inside the instance: highest flood surface first
        // (each dome fills from its top), so the pieces meet in the valleys.
        struct Item {
            float level;
            int index;
            bool operator<(const Item& o) const { return level < o.level; }
        };
        std::priority_queue<Item> queue;
        const auto inside = [&](int x, int y) {
            return x >= 0 && y >= 0 && x < box.width && y < box.height && labels(box.y + y, box.x + x) == cur;
        };
        const auto push_neighbours = [&](int x, int y) {
            static constexpr int d[4][2] = {{1, 0}, {-1, 0}, {0, 1}, {0, -1}};
            for (const auto& dd : d) {
                const int nx = x + dd[0], ny = y + dd[1];
                if (inside(nx, ny) && piece(ny, nx) == 0)
                    queue.push({seg.flood_height(box.y + ny, box.x + nx), ny * box.width + nx});
            }
        };
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (piece(y, x) > 0)
                    push_neighbours(x, y);
        while (!queue.empty()) {
            const Item it = queue.top();
            queue.pop();
            const int x = it.index % box.width, y = it.index / box.width;
            if (piece(y, x) != 0)
                continue;
            // The piece of the first assigned 4-neighbour, in a fixed order.
            int from = 0;
            if (x + 1 < box.width && piece(y, x + 1) > 0)
                from = piece(y, x + 1);
            else if (x > 0 && piece(y, x - 1) > 0)
                from = piece(y, x - 1);
            else if (y + 1 < box.height && piece(y + 1, x) > 0)
                from = piece(y + 1, x);
            else if (y > 0 && piece(y - 1, x) > 0)
                from = piece(y - 1, x);
            piece(y, x) = from;
            push_neighbours(x, y);
        }
        std::vector<int> area(prevs.size() + 1, 0);
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y))
                    ++area[static_cast<size_t>(piece(y, x))];
        if (area[0] > 0 || std::any_of(area.begin() + 1, area.end(), [&](int a) { return a < min_px; }))
            continue; // a piece too small to be a cap (or cut off): keep the instance whole
        // A piece of a cap not yet established must be a dome of its own
        // here too: its top at least split_min_dynamic_mm above the highest
        // point where it meets another piece. (A cap the previous scan cut
        // in two has the cut across its top: the new piece has no dynamic,
        // and the cap stays whole, so an over-split does not live on.)
        std::vector<float> peak(prevs.size() + 1, -1e9f), saddle(prevs.size() + 1, -1e9f);
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x) {
                if (!inside(x, y))
                    continue;
                const int k = piece(y, x);
                const float level = seg.flood_height(box.y + y, box.x + x);
                peak[static_cast<size_t>(k)] = std::max(peak[static_cast<size_t>(k)], level);
                const bool meets = (inside(x + 1, y) && piece(y, x + 1) != k) ||
                                   (inside(x - 1, y) && piece(y, x - 1) != k) ||
                                   (inside(x, y + 1) && piece(y + 1, x) != k) ||
                                   (inside(x, y - 1) && piece(y - 1, x) != k);
                if (meets)
                    saddle[static_cast<size_t>(k)] = std::max(saddle[static_cast<size_t>(k)], level);
            }
        bool domes = true;
        for (size_t k = 1; k <= prevs.size(); ++k) {
            const auto p = static_cast<size_t>(prevs[k - 1]);
            const bool vouched = p < established.size() && established[p];
            domes = domes && (vouched || peak[k] - saddle[k] >= config.split_min_dynamic_mm);
        }
        if (!domes)
            continue;
        // And each piece is shaped like a cap, as the flood's instances must
        // be (a sliver cut off a cap's side is not one).
        cv::Mat1i crop(box.size(), 0);
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y))
                    crop(y, x) = piece(y, x);
        bool shaped = true;
        for (const CapMeasurement& m : measure_caps(crop, seg.height(box), sub_raster(raster, box)))
            shaped = shaped && m.feret_mm <= config.max_elongation * m.visible_diameter_mm &&
                     m.visible_diameter_mm <= 1.5 * config.max_cap_diameter_mm;
        if (!shaped)
            continue;
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (inside(x, y) && piece(y, x) > 1)
                    labels(box.y + y, box.x + x) = next_label + piece(y, x) - 2;
        changed.push_back(cur);
        for (size_t k = 1; k < prevs.size(); ++k)
            changed.push_back(next_label++);
        ++splits;
    }
    if (splits == 0)
        return 0;
    // No pixel became casing, so only the split instances' measurements change.
    seg.labels = labels;
    remeasure(seg, changed, cv::Mat1b(), raster);
    seg.split_by_previous += splits;
    return splits;
}

int reclaim_previous(Segmentation& seg, const cv::Mat& previous_labels, const Raster& raster,
                     const SegmentConfig& config) {
    if (previous_labels.empty() || seg.labels.empty() || previous_labels.size() != seg.labels.size() ||
        seg.height.empty() || seg.foreground.size() != seg.labels.size())
        return 0;
    cv::Mat1i labels = seg.labels.clone();
    const cv::Mat1i prev = previous_labels;
    const cv::Mat1f& height = seg.height;
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    const int min_px = min_cap_px(raster, config);
    const int prev_count = max_label(prev);
    if (prev_count <= 0)
        return 0;
    // Per previous cap: its pixels that are cap foreground now (cap colour,
    // cap height, not a rim) and in no instance.
    const LabelBoxes boxes = label_boxes(prev, prev_count);
    std::vector<int> free_px(static_cast<size_t>(prev_count) + 1, 0);
    const auto is_free = [&](int y, int x) { return labels(y, x) == 0 && seg.foreground(y, x) != 0; };
    for (int y = 0; y < prev.rows; ++y)
        for (int x = 0; x < prev.cols; ++x)
            if (prev(y, x) > 0 && is_free(y, x))
                ++free_px[static_cast<size_t>(prev(y, x))];
    const int grow_px = std::max(0, static_cast<int>(std::lround(config.reclaim_grow_mm / mm_per_px)));
    constexpr float kAboveTopMm = 0.5f; // growth stays below the cap's own top (not up a neighbour's flank)
    int next_label = static_cast<int>(seg.caps.size()) + 1;
    int reclaimed = 0;
    std::vector<int> added;
    cv::Mat1b taken(labels.size(), uint8_t{0});
    for (int p = 1; p <= prev_count; ++p) {
        const auto pi = static_cast<size_t>(p);
        const int area = boxes.area[pi];
        // Only a cap still standing where it stood that no instance holds
        // even in part (a merge is split_by_previous's).
        if (area < min_px || 4 * free_px[pi] < 3 * area)
            continue;
        const cv::Rect box = (boxes.box[pi] + cv::Size(2 * grow_px, 2 * grow_px) - cv::Point(grow_px, grow_px)) &
                             cv::Rect(0, 0, labels.cols, labels.rows);
        cv::Mat1b piece(box.size(), uint8_t{0});
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (prev(box.y + y, box.x + x) == p && is_free(box.y + y, box.x + x))
                    piece(y, x) = 255;
        // Its largest 8-connected part.
        cv::Mat1i parts;
        cv::Mat stats, centroids;
        const int n = cv::connectedComponentsWithStats(piece, parts, stats, centroids, 8, CV_32S);
        int best = 0;
        for (int k = 1; k < n; ++k)
            if (best == 0 || stats.at<int>(k, cv::CC_STAT_AREA) > stats.at<int>(best, cv::CC_STAT_AREA))
                best = k;
        if (best == 0 || stats.at<int>(best, cv::CC_STAT_AREA) < min_px)
            continue;
        piece = parts == best;
        float top = -1e9f;
        for (int y = 0; y < box.height; ++y)
            for (int x = 0; x < box.width; ++x)
                if (piece(y, x))
                    top = std::max(top, height(box.y + y, box.x + x));
        for (int g = 0; g < grow_px; ++g) {
            cv::Mat1b grown;
            cv::dilate(piece, grown, cv::Mat());
            for (int y = 0; y < box.height; ++y)
                for (int x = 0; x < box.width; ++x)
                    if (grown(y, x) && !piece(y, x) && is_free(box.y + y, box.x + x) &&
                        height(box.y + y, box.x + x) <= top + kAboveTopMm)
                        piece(y, x) = 255;
        }
        // It must still be a cap: a dome, and round enough.
        cv::Mat1i crop(box.size(), 0);
        crop.setTo(1, piece);
        const std::vector<CapMeasurement> m = measure_caps(crop, height(box), sub_raster(raster, box));
        if (m.empty() || m[0].height_mm - m[0].outline_height_mm < config.min_dome_mm ||
            m[0].feret_mm > config.max_elongation * m[0].visible_diameter_mm)
            continue;
        labels(box).setTo(next_label, piece);
        taken(box).setTo(255, piece);
        added.push_back(next_label++);
        ++reclaimed;
    }
    if (reclaimed == 0)
        return 0;
    // The new caps, and their neighbours, whose outlines now meet a cap
    // where they met casing.
    seg.labels = labels;
    remeasure(seg, added, taken, raster);
    seg.reclaimed += reclaimed;
    return reclaimed;
}

Segmentation segment(const cv::Mat& rgb, const cv::Mat& height_mm, const Raster& raster, const SegmentConfig& config,
                     const StageHook& hook) {
    check_inputs(rgb, height_mm);
    Segmentation out;
    const double mm_per_px = std::sqrt(raster.mm_per_px_x * raster.mm_per_px_y);
    if (rgb.empty() || !(mm_per_px > 0)) {
        out.labels = cv::Mat1i::zeros(rgb.size());
        out.warnings.push_back("empty mosaic: nothing to segment");
        return out;
    }
    const int min_side_px = static_cast<int>(std::ceil(std::sqrt(config.min_cap_area_mm2) / mm_per_px));
    if (rgb.cols < min_side_px || rgb.rows < min_side_px) {
        out.labels = cv::Mat1i::zeros(rgb.size());
        out.warnings.push_back("mosaic of " + std::to_string(rgb.cols) + "x" + std::to_string(rgb.rows) +
                               " px is smaller than the smallest cap: nothing to segment");
        return out;
    }
    if (mm_per_px > kFinestNeededMmPerPx) {
        char text[200];
        std::snprintf(text, sizeof text,
                      "mosaic at %.1f mm/px is coarse for segmentation: a 10 mm cap spans %.0f px and a bin rim "
                      "%.0f; expect merged and missed caps above %.0f mm/px",
                      mm_per_px, 10.0 / mm_per_px, 10.0 / mm_per_px, kFinestNeededMmPerPx);
        out.warnings.push_back(text);
    }
    const Preprocessed pre = preprocess(rgb, height_mm, config, &out.warnings);
    if (hook)
        hook("preprocess");
    if (config.method == SegmentMethod::RdGuideNet) {
        out.labels = segment_rd_guidenet(pre, mm_per_px, config, hook, out);
        out.caps = measure_caps(out.labels, pre.height, raster);
        if (hook)
            hook("measure");
    } else {
        out.labels = segment_watershed(pre, raster, mm_per_px, config, hook, out); // measures as it validates
    }
    return out;
}

} // namespace capwatch::pipeline
