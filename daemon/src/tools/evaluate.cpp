#include "capwatch/daemon/tools/evaluate.h"

#include "capwatch/pipeline/assignment.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>
#include <unordered_map>

namespace capwatch::app {

cv::Mat resample_labels(const cv::Mat& labels, const storage::RasterInfo& from, const storage::RasterInfo& to,
                        cv::Size to_size) {
    cv::Mat1w out = cv::Mat1w::zeros(to_size);
    if (labels.empty())
        return out;
    const cv::Mat1w in = labels;
    // Column and row lookups: the rasters are axis-aligned.
    std::vector<int> col(static_cast<size_t>(to_size.width)), row(static_cast<size_t>(to_size.height));
    for (int u = 0; u < to_size.width; ++u) {
        const double x = to.x0_mm + (u + 0.5) * to.mm_per_px_x;
        col[static_cast<size_t>(u)] = static_cast<int>(std::floor((x - from.x0_mm) / from.mm_per_px_x));
    }
    for (int v = 0; v < to_size.height; ++v) {
        const double y = to.y0_mm + (v + 0.5) * to.mm_per_px_y;
        row[static_cast<size_t>(v)] = static_cast<int>(std::floor((y - from.y0_mm) / from.mm_per_px_y));
    }
    for (int v = 0; v < to_size.height; ++v) {
        const int r = row[static_cast<size_t>(v)];
        if (r < 0 || r >= in.rows)
            continue;
        for (int u = 0; u < to_size.width; ++u) {
            const int c = col[static_cast<size_t>(u)];
            if (c >= 0 && c < in.cols)
                out(v, u) = in(r, c);
        }
    }
    return out;
}

namespace {

struct Pair {
    int gt, pred;
    long inter;
    double iou;
};

// One-to-one matches at `threshold`, highest IoU first.
std::vector<Pair> match_at(const std::vector<Pair>& pairs, double threshold) {
    std::vector<Pair> sorted;
    for (const Pair& p : pairs)
        if (p.iou >= threshold)
            sorted.push_back(p);
    std::sort(sorted.begin(), sorted.end(), [](const Pair& a, const Pair& b) { return a.iou > b.iou; });
    std::vector<Pair> out;
    std::unordered_map<int, bool> gt_used, pred_used;
    for (const Pair& p : sorted) {
        if (gt_used[p.gt] || pred_used[p.pred])
            continue;
        gt_used[p.gt] = pred_used[p.pred] = true;
        out.push_back(p);
    }
    return out;
}

} // namespace

ScanScore score_scan(const storage::GroundTruth& truth, const storage::ScanExport& prediction,
                     double ignore_area_mm2) {
    ScanScore s;
    s.scan_id = prediction.scan_id;
    s.bed_x0_mm = truth.raster.x0_mm;
    s.bed_x1_mm = truth.raster.x0_mm + truth.labels.cols * truth.raster.mm_per_px_x;
    s.bed_y0_mm = truth.raster.y0_mm;
    s.bed_y1_mm = truth.raster.y0_mm + truth.labels.rows * truth.raster.mm_per_px_y;
    const cv::Mat1w gt = truth.labels;
    const cv::Mat1w pred = resample_labels(prediction.labels, prediction.raster, truth.raster, gt.size());
    const double px_mm2 = truth.raster.mm_per_px_x * truth.raster.mm_per_px_y;

    std::unordered_map<int, long> gt_area, pred_area;
    std::unordered_map<uint32_t, long> inter;
    for (int v = 0; v < gt.rows; ++v)
        for (int u = 0; u < gt.cols; ++u) {
            const int g = gt(v, u), p = pred(v, u);
            if (g)
                ++gt_area[g];
            if (p)
                ++pred_area[p];
            if (g && p)
                ++inter[uint32_t(g) << 16 | uint32_t(p)];
            s.pixels.tp += g && p;
            s.pixels.fp += !g && p;
            s.pixels.fn += g && !p;
        }
    auto ignored = [&](int g) { return gt_area[g] * px_mm2 < ignore_area_mm2; };
    s.gt_caps = static_cast<long>(gt_area.size());
    for (const auto& [g, a] : gt_area)
        s.ignored_caps += ignored(g);
    s.predicted = static_cast<long>(pred_area.size());

    std::vector<Pair> pairs;
    // The truth cap each prediction overlaps most, for the ignore rule.
    std::unordered_map<int, std::pair<int, long>> best_gt_of_pred;
    for (const auto& [key, n] : inter) {
        const int g = static_cast<int>(key >> 16), p = static_cast<int>(key & 0xffff);
        pairs.push_back({g, p, n, double(n) / double(gt_area[g] + pred_area[p] - n)});
        auto& best = best_gt_of_pred[p];
        if (n > best.second)
            best = {g, n};
    }
    std::map<int, const storage::ExportMushroom*> pred_by_id;
    for (const auto& m : prediction.mushrooms)
        pred_by_id[m.id] = &m;
    std::map<int, const storage::GtMushroom*> gt_by_id;
    for (const auto& m : truth.mushrooms)
        gt_by_id[m.id] = &m;

    for (const double threshold : {0.5, 0.7}) {
        MatchCounts& c = threshold == 0.5 ? s.at50 : s.at70;
        const std::vector<Pair> matches = match_at(pairs, threshold);
        std::unordered_map<int, bool> gt_matched, pred_matched;
        for (const Pair& m : matches) {
            gt_matched[m.gt] = pred_matched[m.pred] = true;
            if (ignored(m.gt))
                continue; // found on a cap too small to count: neither hit nor false alarm
            ++c.tp;
            if (threshold == 0.5) {
                s.matches.emplace_back(m.gt, m.pred);
                const auto gi = gt_by_id.find(m.gt);
                const auto pi = pred_by_id.find(m.pred);
                if (gi != gt_by_id.end() && pi != pred_by_id.end()) {
                    const auto& g = *gi->second;
                    const auto& p = *pi->second;
                    s.diameter_error_mm.push_back(g.cap_diameter_mm - p.cap_diameter_mm);
                    s.height_error_mm.push_back(g.cap_height_mm - p.cap_height_mm);
                    s.centroid_error_mm.push_back(std::hypot(g.x_mm - p.x_mm, g.y_mm - p.y_mm));
                    s.centre_errors.push_back({g.x_mm, g.y_mm, p.x_mm - g.x_mm, p.y_mm - g.y_mm});
                }
            }
        }
        for (const auto& [g, a] : gt_area)
            if (!gt_matched[g] && !ignored(g)) {
                ++c.fn;
                if (threshold == 0.5)
                    s.missed_ids.push_back(g);
            }
        for (const auto& [p, a] : pred_area) {
            if (pred_matched[p])
                continue;
            // Mostly on a cap under the area floor: not a false positive.
            const auto it = best_gt_of_pred.find(p);
            if (it != best_gt_of_pred.end() && ignored(it->second.first) && 2 * it->second.second >= a)
                continue;
            ++c.fp;
            if (threshold == 0.5)
                s.false_positive_ids.push_back(p);
        }
    }
    std::sort(s.missed_ids.begin(), s.missed_ids.end());
    std::sort(s.false_positive_ids.begin(), s.false_positive_ids.end());
    for (const auto& [g, a] : gt_area)
        if (!ignored(g))
            s.counted_truth_ids.push_back(g);
    std::sort(s.counted_truth_ids.begin(), s.counted_truth_ids.end());
    s.truth_harvested_ids = truth.harvested_ids;
    s.export_harvested_ids = prediction.harvested_ids;
    return s;
}

void EvalSummary::add(ScanScore score) {
    at50.add(score.at50);
    at70.add(score.at70);
    pixels.add(score.pixels);
    gt_caps += score.gt_caps;
    ignored_caps += score.ignored_caps;
    predicted += score.predicted;
    auto append = [](std::vector<double>& to, const std::vector<double>& from) {
        to.insert(to.end(), from.begin(), from.end());
    };
    append(diameter_error_mm, score.diameter_error_mm);
    append(height_error_mm, score.height_error_mm);
    append(centroid_error_mm, score.centroid_error_mm);
    centre_errors.insert(centre_errors.end(), score.centre_errors.begin(), score.centre_errors.end());
    if (scans.empty()) {
        bed_x0_mm = score.bed_x0_mm, bed_x1_mm = score.bed_x1_mm;
        bed_y0_mm = score.bed_y0_mm, bed_y1_mm = score.bed_y1_mm;
    } else {
        bed_x0_mm = std::min(bed_x0_mm, score.bed_x0_mm), bed_x1_mm = std::max(bed_x1_mm, score.bed_x1_mm);
        bed_y0_mm = std::min(bed_y0_mm, score.bed_y0_mm), bed_y1_mm = std::max(bed_y1_mm, score.bed_y1_mm);
    }
    scans.push_back(std::move(score));
}

RegionGrid region_grid(const std::vector<CentreError>& errors, double x0_mm, double x1_mm, double y0_mm,
                       double y1_mm) {
    RegionGrid grid;
    const double w = (x1_mm - x0_mm) / 3.0, h = (y1_mm - y0_mm) / 3.0;
    for (int row = 0; row < 3; ++row)
        for (int col = 0; col < 3; ++col) {
            RegionCell& c = grid.cells[static_cast<size_t>(row * 3 + col)];
            c.x0_mm = x0_mm + col * w, c.x1_mm = x0_mm + (col + 1) * w;
            c.y0_mm = y0_mm + row * h, c.y1_mm = y0_mm + (row + 1) * h;
        }
    if (w <= 0 || h <= 0)
        return grid;
    for (const CentreError& e : errors) {
        const int col = std::clamp(static_cast<int>((e.x_mm - x0_mm) / w), 0, 2);
        const int row = std::clamp(static_cast<int>((e.y_mm - y0_mm) / h), 0, 2);
        RegionCell& c = grid.cells[static_cast<size_t>(row * 3 + col)];
        ++c.caps;
        c.mean_dx_mm += e.dx_mm;
        c.mean_dy_mm += e.dy_mm;
        c.mae_mm += std::hypot(e.dx_mm, e.dy_mm);
    }
    for (RegionCell& c : grid.cells)
        if (c.caps > 0) {
            const double n = static_cast<double>(c.caps);
            c.mean_dx_mm /= n, c.mean_dy_mm /= n, c.mae_mm /= n;
        }
    return grid;
}

double RegionGrid::worst_mae_mm() const {
    double worst = 0;
    for (const RegionCell& c : cells)
        if (c.caps > 0)
            worst = std::max(worst, c.mae_mm);
    return worst;
}

TrackingFigures EvalSummary::tracking() const {
    TrackingFigures f;
    // Per mushroom: the export id matched in each scan it is counted in (0: none).
    std::map<int, std::vector<int>> sequence;
    std::map<int, std::set<int>> truths_of_export; // export id -> truth ids it was matched to
    std::map<std::pair<int, int>, long> together;  // (truth, export) -> scans matched
    long truth_detections = 0, export_detections = 0;
    for (size_t k = 0; k < scans.size(); ++k) {
        const ScanScore& s = scans[k];
        std::map<int, int> match(s.matches.begin(), s.matches.end());
        for (const int g : s.counted_truth_ids) {
            const auto it = match.find(g);
            sequence[g].push_back(it == match.end() ? 0 : it->second);
        }
        for (const auto& [g, p] : s.matches) {
            truths_of_export[p].insert(g);
            ++together[{g, p}];
        }
        truth_detections += static_cast<long>(s.counted_truth_ids.size());
        export_detections += s.at50.tp + s.at50.fp; // the counted ones: not those on caps under the floor
        // Harvests: picked since the last scan and matched in it.
        if (k > 0) {
            std::map<int, int> before(scans[k - 1].matches.begin(), scans[k - 1].matches.end());
            const std::set<int> reported(s.export_harvested_ids.begin(), s.export_harvested_ids.end());
            for (const int h : s.truth_harvested_ids) {
                const auto it = before.find(h);
                if (it == before.end())
                    continue;
                ++f.harvests;
                f.harvests_detected += reported.count(it->second) > 0;
            }
        }
    }
    for (const auto& [g, seq] : sequence) {
        ++f.truth_tracks;
        int last = 0;
        bool consistent = true;
        for (const int p : seq) {
            if (p == 0 || (seq.front() != p))
                consistent = false;
            if (p != 0 && last != 0 && p != last)
                ++f.id_switches;
            if (p != 0)
                last = p;
        }
        if (consistent && truths_of_export[seq.front()].size() == 1)
            ++f.consistent_tracks;
    }
    // IDF1: the best one-to-one pairing of truth and export tracks by the
    // scans they share.
    std::map<int, int> truth_index, export_index;
    std::vector<pipeline::WeightedEdge> edges;
    for (const auto& [key, n] : together) {
        const int gi = truth_index.try_emplace(key.first, static_cast<int>(truth_index.size())).first->second;
        const int pi = export_index.try_emplace(key.second, static_cast<int>(export_index.size())).first->second;
        edges.push_back({gi, pi, static_cast<double>(n)});
    }
    long idtp = 0;
    for (const auto& [gi, pi] : pipeline::max_weight_matching(static_cast<int>(truth_index.size()),
                                                              static_cast<int>(export_index.size()), edges))
        for (const auto& e : edges)
            if (e.left == gi && e.right == pi)
                idtp += static_cast<long>(e.weight);
    const long idfn = truth_detections - idtp, idfp = export_detections - idtp;
    f.idf1 = idtp ? 2.0 * idtp / double(2 * idtp + idfp + idfn) : 0.0;
    return f;
}

double EvalSummary::mae(const std::vector<double>& errors) {
    if (errors.empty())
        return 0.0;
    double sum = 0;
    for (const double e : errors)
        sum += std::abs(e);
    return sum / static_cast<double>(errors.size());
}

EvalSummary evaluate_exports(const std::filesystem::path& capture_set, const std::filesystem::path& exports,
                             double ignore_area_mm2, bool& tracked) {
    const storage::CaptureSet set = storage::CaptureSet::open(capture_set);
    const std::vector<std::string> exported = storage::exported_scan_ids(exports);
    if (exported.empty())
        throw storage::FormatError(exports.string() + ": holds no scan exports (<scan_id>/scan.json)");
    EvalSummary summary;
    // Over scans of a growing bed some scan's ids are not 1 to N when a
    // tracker numbered them. A tracker that lost nothing over a stretch
    // with no picking numbers them 1 to N too; its ids then stay on their
    // caps from scan to scan, where per-scan numbering (capwatch segment's,
    // in raster order) moves whenever a cap is added before them.
    bool renumbered_each_scan = true;
    long same_id_pairs = 0, same_id_still = 0;
    std::map<int, cv::Point2d> last_position;
    for (const std::string& id : exported) {
        if (!set.has_ground_truth(id))
            throw storage::FormatError((set.scan_dir(id) / "gt").string() + ": no ground truth for exported scan " + id);
        const storage::GroundTruth truth = set.read_ground_truth(id);
        const storage::ScanExport prediction = storage::read_scan_export(exports / id);
        std::vector<int> ids;
        for (const auto& m : prediction.mushrooms)
            ids.push_back(m.id);
        std::sort(ids.begin(), ids.end());
        for (size_t k = 0; k < ids.size(); ++k)
            renumbered_each_scan = renumbered_each_scan && ids[k] == static_cast<int>(k) + 1;
        std::map<int, cv::Point2d> position;
        for (const auto& m : prediction.mushrooms) {
            position[m.id] = {m.x_mm, m.y_mm};
            const auto before = last_position.find(m.id);
            if (before != last_position.end()) {
                ++same_id_pairs;
                same_id_still += cv::norm(before->second - position[m.id]) < 3.0;
            }
        }
        last_position = std::move(position);
        summary.add(score_scan(truth, prediction, ignore_area_mm2));
    }
    tracked = !renumbered_each_scan || (same_id_pairs > 0 && same_id_still >= 0.95 * static_cast<double>(same_id_pairs) &&
                                        exported.size() > 1);
    return summary;
}

} // namespace capwatch::app
