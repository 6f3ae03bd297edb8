// Normalised cross-correlation over the cells valid in both images, for
// matching strips on the casing alone. OpenCV's matchTemplate takes a mask
// for the template only, and six of its unmasked correlations (the
// spatial-domain form of Padfield's masked NCC) cost ~17 ms a strip through
// its DFT; the search here is small and the template large, so the sums are
// formed directly, coarse to fine.
#include "internal.h"

#include <opencv2/imgproc.hpp>

#include <algorithm>
#include <cmath>

namespace capwatch::pipeline::detail {
namespace {

// One image ready for the sums: its mask, and its values centred on its own
// mean and zero where invalid, and their squares.
struct Prepared {
    cv::Mat1f mask, value, square;
    double cells = 0.0;
};

Prepared prepare(const GridValues& g) {
    Prepared p;
    g.valid.convertTo(p.mask, CV_32F);
    p.cells = cv::sum(p.mask)[0];
    const double mean = p.cells > 0 ? cv::sum(g.value.mul(p.mask))[0] / p.cells : 0.0;
    p.value = (g.value - mean).mul(p.mask);
    p.square = p.value.mul(p.value);
    return p;
}

// Averages 2 x 2 cells; a coarse cell is valid when two of its four are.
GridValues pool(const GridValues& g) {
    const int w = g.value.cols / 2, h = g.value.rows / 2;
    GridValues out{cv::Mat1f(h, w, 0.0f), cv::Mat1b(h, w, uint8_t{0})};
    for (int r = 0; r < h; ++r)
        for (int c = 0; c < w; ++c) {
            float sum = 0.0f;
            int n = 0;
            for (int k = 0; k < 4; ++k) {
                const int rr = 2 * r + (k >> 1), cc = 2 * c + (k & 1);
                if (g.valid(rr, cc)) {
                    sum += g.value(rr, cc);
                    ++n;
                }
            }
            if (n >= 2) {
                out.value(r, c) = sum / static_cast<float>(n);
                out.valid(r, c) = 1;
            }
        }
    return out;
}

// The masked NCC of `t` at offset (dx, dy) in `s`; -1 where under
// `min_overlap` of the template's valid cells overlap valid search cells.
float score_at(const Prepared& s, const Prepared& t, int dx, int dy, double min_overlap) {
    // Lanes of independent sums vectorise without reassociating the floats.
    constexpr int kLanes = 8;
    const int tw = t.mask.cols;
    double sum[6] = {};
    for (int r = 0; r < t.mask.rows; ++r) {
        const float *m_t = t.mask[r], *v_t = t.value[r], *q_t = t.square[r];
        const float *m_s = s.mask[r + dy] + dx, *v_s = s.value[r + dy] + dx, *q_s = s.square[r + dy] + dx;
        float lane[6][kLanes] = {};
        int c = 0;
        for (; c + kLanes <= tw; c += kLanes)
            for (int j = 0; j < kLanes; ++j) {
                lane[0][j] += m_t[c + j] * m_s[c + j];
                lane[1][j] += m_t[c + j] * v_s[c + j];
                lane[2][j] += m_t[c + j] * q_s[c + j];
                lane[3][j] += v_t[c + j] * m_s[c + j];
                lane[4][j] += v_t[c + j] * v_s[c + j];
                lane[5][j] += q_t[c + j] * m_s[c + j];
            }
        for (; c < tw; ++c) {
            lane[0][0] += m_t[c] * m_s[c];
            lane[1][0] += m_t[c] * v_s[c];
            lane[2][0] += m_t[c] * q_s[c];
            lane[3][0] += v_t[c] * m_s[c];
            lane[4][0] += v_t[c] * v_s[c];
            lane[5][0] += q_t[c] * m_s[c];
        }
        for (int i = 0; i < 6; ++i)
            for (int j = 0; j < kLanes; ++j)
                sum[i] += lane[i][j];
    }
    const double k = sum[0];
    if (k < min_overlap * t.cells)
        return -1.0f;
    const double s_sum = sum[1], t_sum = sum[3];
    const double st = sum[4] - s_sum * t_sum / k;
    const double vs = sum[2] - s_sum * s_sum / k;
    const double vt = sum[5] - t_sum * t_sum / k;
    if (!(vs > 1e-6 * k && vt > 1e-6 * k))
        return -1.0f;
    return static_cast<float>(st / std::sqrt(vs * vt));
}

// Scores every offset of `window` (in result coordinates) into `result`.
void score_window(const Prepared& s, const Prepared& t, const cv::Rect& window, double min_overlap,
                  cv::Mat1f& result) {
    const cv::Rect w = window & cv::Rect(0, 0, result.cols, result.rows);
    for (int dy = w.y; dy < w.y + w.height; ++dy)
        for (int dx = w.x; dx < w.x + w.width; ++dx)
            if (result(dy, dx) == -2.0f)
                result(dy, dx) = score_at(s, t, dx, dy, min_overlap);
}

} // namespace

MatchResult match_template_masked(const GridValues& search, const GridValues& templ, double min_score,
                                  double min_overlap) {
    MatchResult out;
    const cv::Size ss = search.value.size(), ts = templ.value.size();
    if (ts.empty() || ss.width < ts.width || ss.height < ts.height) {
        out.reason = "search image smaller than the template";
        return out;
    }
    const Prepared t = prepare(templ), s = prepare(search);
    // The template's values are centred on their mean: the sum of their
    // squares is the cells' variance.
    const double sd = t.cells > 0 ? std::sqrt(cv::sum(t.square)[0] / t.cells) : 0.0;
    if (t.cells < 16 || sd < 1.0) {
        out.reason = "template has no texture (dark or blank frame)";
        return out;
    }
    // -2: not scored (yet); unscored offsets end as -1.
    cv::Mat1f result(ss.height - ts.height + 1, ss.width - ts.width + 1, -2.0f);
    cv::Rect window(0, 0, result.cols, result.rows);
    // Over a wide search, first at half the resolution (a sixteenth of the
    // work), then the full resolution near its peak.
    if (result.cols > 5 && result.rows > 5) {
        const Prepared tc = prepare(pool(templ)), sc = prepare(pool(search));
        cv::Mat1f coarse(sc.mask.rows - tc.mask.rows + 1, sc.mask.cols - tc.mask.cols + 1, -2.0f);
        score_window(sc, tc, cv::Rect(0, 0, coarse.cols, coarse.rows), min_overlap, coarse);
        cv::Point at;
        cv::minMaxLoc(coarse, nullptr, nullptr, nullptr, &at);
        window = cv::Rect(2 * at.x - 2, 2 * at.y - 2, 5, 5);
    }
    score_window(s, t, window, min_overlap, result);
    // A peak on the window's border may be a ridge the coarse search cut:
    // widen until the peak is inside the window or the window is everything.
    for (;;) {
        cv::Mat1f inner = result.clone();
        inner.setTo(-1.0f, inner == -2.0f);
        cv::Point at;
        cv::minMaxLoc(inner, nullptr, nullptr, nullptr, &at);
        const cv::Rect clipped = window & cv::Rect(0, 0, result.cols, result.rows);
        const bool on_border = (at.x == clipped.x && at.x > 0) || (at.y == clipped.y && at.y > 0) ||
                               (at.x == clipped.x + clipped.width - 1 && at.x + 1 < result.cols) ||
                               (at.y == clipped.y + clipped.height - 1 && at.y + 1 < result.rows);
        if (!on_border || clipped == cv::Rect(0, 0, result.cols, result.rows)) {
            result = inner;
            break;
        }
        window = cv::Rect(window.x - 2, window.y - 2, window.width + 4, window.height + 4);
        score_window(s, t, window, min_overlap, result);
    }
    return peak_of(result, min_score, true);
}

} // namespace capwatch::pipeline::detail
