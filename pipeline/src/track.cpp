#include "capwatch/pipeline/track.h"

#include "capwatch/pipeline/assignment.h"

#include <algorithm>
#include <map>
#include <cmath>
#include <unordered_map>

namespace capwatch::pipeline {

const char* to_string(TrackState state) {
    switch (state) {
    case TrackState::Growing: return "growing";
    case TrackState::Missing: return "missing";
    case TrackState::Harvested: return "harvested";
    case TrackState::Lost: return "lost";
    }
    return "?";
}

const char* to_string(TrackEventKind kind) {
    switch (kind) {
    case TrackEventKind::Appeared: return "appeared";
    case TrackEventKind::Harvested: return "harvested";
    case TrackEventKind::Missing: return "missing";
    case TrackEventKind::Lost: return "lost";
    case TrackEventKind::Refound: return "refound";
    }
    return "?";
}

// Mask IoU of the previous scan's instances with this scan's, as edges
// (track index, cap index, IoU) at IoU >= min_iou.
std::vector<WeightedEdge> Tracker::iou_edges(const cv::Mat& labels_in, size_t cap_count) const {
    std::vector<WeightedEdge> edges;
    const cv::Mat1i labels = labels_in;
    if (m_previous_labels.empty() || m_previous_labels.size() != labels.size())
        return edges;
    std::unordered_map<int, int> track_index;
    for (size_t i = 0; i < m_tracks.size(); ++i)
        track_index[m_tracks[i].id] = static_cast<int>(i);
    const cv::Mat1i prev = m_previous_labels;
    std::unordered_map<uint64_t, int> inter;
    std::vector<int> prev_area(m_previous_ids.size(), 0), cur_area(cap_count + 1, 0);
    for (int y = 0; y < labels.rows; ++y) {
        const int* pr = prev.ptr<int>(y);
        const int* cr = labels.ptr<int>(y);
        for (int x = 0; x < labels.cols; ++x) {
            const int a = pr[x], b = cr[x];
            if (a > 0 && static_cast<size_t>(a) < prev_area.size())
                ++prev_area[static_cast<size_t>(a)];
            if (b > 0 && static_cast<size_t>(b) < cur_area.size())
                ++cur_area[static_cast<size_t>(b)];
            if (a > 0 && b > 0)
                ++inter[uint64_t(a) << 32 | uint32_t(b)];
        }
    }
    for (const auto& [key, n] : inter) {
        const auto a = static_cast<size_t>(key >> 32), b = static_cast<size_t>(key & 0xffffffffu);
        if (a >= m_previous_ids.size() || b >= cur_area.size())
            continue;
        const double iou = double(n) / double(prev_area[a] + cur_area[b] - n);
        const auto it = track_index.find(m_previous_ids[a]);
        if (iou >= m_config.min_iou && it != track_index.end())
            edges.push_back({it->second, static_cast<int>(b) - 1, iou});
    }
    return edges;
}

Tracker::Tracker(TrackConfig config, int next_id) : m_config(config), m_next_id(std::max(1, next_id)) {}

void Tracker::restore(const Track& track) {
    m_tracks.push_back(track);
    m_next_id = std::max(m_next_id, track.id + 1);
}

TrackUpdate Tracker::update(const cv::Mat& labels, const std::vector<CapMeasurement>& caps) {
    ++m_scan;
    TrackUpdate out =
        m_config.method == TrackMethod::IouHungarian ? update_iou(labels, caps) : update_bed(labels, caps);
    // Tracks that ended leave the open set.
    m_tracks.erase(std::remove_if(m_tracks.begin(), m_tracks.end(),
                                  [&](const Track& t) { return t.missed > m_config.max_missed_scans; }),
                   m_tracks.end());
    return out;
}

// Unmatched tracks: missing, harvested at once, or ended.
void Tracker::close_unmatched(const std::vector<char>& matched, TrackUpdate& out) {
    // Which tracks seen last scan vanished this one, for the neighbour test.
    // (Before any count changes: neighbours are the tracks seen last scan
    // or now.)
    std::vector<char> vanished(m_tracks.size(), 0), present(m_tracks.size(), 0);
    for (size_t i = 0; i < m_tracks.size(); ++i) {
        vanished[i] = !matched[i] && m_tracks[i].missed == 0;
        present[i] = matched[i] || m_tracks[i].missed == 0;
    }
    const double r2 = m_config.neighbour_radius_mm * m_config.neighbour_radius_mm;
    for (size_t i = 0; i < m_tracks.size(); ++i) {
        Track& t = m_tracks[i];
        if (matched[i])
            continue;
        ++t.missed;
        if (t.missed == 1) {
            int near = 0, gone = 0;
            for (size_t j = 0; j < m_tracks.size(); ++j) {
                if (j == i || !present[j])
                    continue;
                const cv::Point2d d = m_tracks[j].centre_mm - t.centre_mm;
                if (d.dot(d) > r2)
                    continue;
                ++near;
                gone += vanished[j];
            }
            const bool neighbours_stayed = near == 0 || 2 * gone < near;
            if (t.diameter_mm >= m_config.pick_diameter_mm && neighbours_stayed) {
                t.state = TrackState::Harvested;
                out.events.push_back({t.id, TrackEventKind::Harvested});
            } else {
                t.state = TrackState::Missing;
                out.events.push_back({t.id, TrackEventKind::Missing});
            }
        }
        if (t.missed > m_config.max_missed_scans && t.state == TrackState::Missing) {
            t.state = TrackState::Lost;
            out.events.push_back({t.id, TrackEventKind::Lost});
        }
    }
}

namespace {

// Sums the weights of duplicate (left, right) edges.
std::vector<WeightedEdge> merged_edges(const std::vector<WeightedEdge>& edges) {
    std::map<std::pair<int, int>, double> sum;
    for (const auto& e : edges)
        sum[{e.left, e.right}] += e.weight;
    std::vector<WeightedEdge> out;
    for (const auto& [key, w] : sum)
        out.push_back({key.first, key.second, w});
    return out;
}

} // namespace

TrackUpdate Tracker::update_bed(const cv::Mat& labels, const std::vector<CapMeasurement>& caps) {
    TrackUpdate out;
    out.id_of_label.assign(caps.size() + 1, 0);
    std::vector<WeightedEdge> edges;
    for (size_t t = 0; t < m_tracks.size(); ++t) {
        const Track& tr = m_tracks[t];
        const double gate = m_config.gate_mm + m_config.gate_share * tr.diameter_mm;
        for (size_t c = 0; c < caps.size(); ++c) {
            const CapMeasurement& cap = caps[c];
            if (cap.area_px <= 0 || cap.diameter_mm < tr.diameter_mm - m_config.max_shrink_mm ||
                cap.diameter_mm > tr.diameter_mm + m_config.max_growth_mm)
                continue;
            const double d = std::hypot(cap.x_mm - tr.centre_mm.x, cap.y_mm - tr.centre_mm.y);
            if (d >= gate)
                continue;
            // Nearer is likelier; a track seen last scan beats one missing
            // for a while at the same distance.
            // Of two pieces of a cap split by one bad scan, the one of the
            // cap's size keeps its id.
            const double size_match =
                std::clamp(1.0 - std::abs(cap.diameter_mm - tr.diameter_mm) / std::max(tr.diameter_mm, 1.0), 0.0, 1.0);
            const double w =
                (1.0 - d / gate) * (0.5 + 0.5 * size_match) * (1.0 - 0.05 * std::min(tr.missed, 10)) + 1e-6;
            edges.push_back({static_cast<int>(t), static_cast<int>(c), w});
        }
    }
    // Masks that overlap the last scan's are evidence too: a partly hidden
    // cap's fitted centre and size can jump when its neighbour grows, its
    // mask does not. Agreement of both adds up.
    for (const WeightedEdge& e : iou_edges(labels, caps.size()))
        edges.push_back(e);
    const auto matches = max_weight_matching(static_cast<int>(m_tracks.size()), static_cast<int>(caps.size()),
                                             merged_edges(edges));
    std::vector<char> track_matched(m_tracks.size(), 0), cap_matched(caps.size(), 0);
    for (const auto& [t, c] : matches) {
        Track& tr = m_tracks[static_cast<size_t>(t)];
        const CapMeasurement& cap = caps[static_cast<size_t>(c)];
        if (tr.missed > 0)
            out.events.push_back({tr.id, TrackEventKind::Refound});
        claim(tr, cap, out);
        track_matched[static_cast<size_t>(t)] = 1;
        cap_matched[static_cast<size_t>(c)] = 1;
    }
    close_unmatched(track_matched, out);
    open_new_tracks(labels, caps, cap_matched, out);
    return out;
}

TrackUpdate Tracker::update_iou(const cv::Mat& labels_in, const std::vector<CapMeasurement>& caps) {
    TrackUpdate out;
    out.id_of_label.assign(caps.size() + 1, 0);
    const cv::Mat1i labels = labels_in;
    const std::vector<WeightedEdge> edges = iou_edges(labels, caps.size());
    const auto matches = max_weight_matching(static_cast<int>(m_tracks.size()), static_cast<int>(caps.size()), edges);
    std::vector<char> track_matched(m_tracks.size(), 0), cap_matched(caps.size(), 0);
    for (const auto& [t, c] : matches) {
        claim(m_tracks[static_cast<size_t>(t)], caps[static_cast<size_t>(c)], out);
        track_matched[static_cast<size_t>(t)] = 1;
        cap_matched[static_cast<size_t>(c)] = 1;
    }
    // The paper's inactive tracks are never matched again: end them now,
    // counting the scans they stay inactive only for their final state.
    for (size_t i = 0; i < m_tracks.size(); ++i)
        if (!track_matched[i] && m_tracks[i].missed == 0) {
            m_tracks[i].missed = 1;
            m_tracks[i].state = TrackState::Missing;
            out.events.push_back({m_tracks[i].id, TrackEventKind::Missing});
        } else if (!track_matched[i]) {
            ++m_tracks[i].missed;
        }
    m_tracks.erase(std::remove_if(m_tracks.begin(), m_tracks.end(), [](const Track& t) { return t.missed > 0; }),
                   m_tracks.end());
    open_new_tracks(labels, caps, cap_matched, out);
    return out;
}

// Caps no track claimed are new mushrooms; this scan's labels and ids are
// kept for the next scan's mask IoU.
void Tracker::open_new_tracks(const cv::Mat& labels, const std::vector<CapMeasurement>& caps,
                              const std::vector<char>& cap_matched, TrackUpdate& out) {
    for (size_t c = 0; c < caps.size(); ++c) {
        if (cap_matched[c] || caps[c].area_px <= 0)
            continue;
        Track tr;
        tr.id = m_next_id++;
        tr.centre_mm = {caps[c].x_mm, caps[c].y_mm};
        tr.diameter_mm = caps[c].diameter_mm;
        tr.last_seen_scan = m_scan;
        tr.scans_seen = 1;
        m_tracks.push_back(tr);
        out.id_of_label[static_cast<size_t>(caps[c].label)] = tr.id;
        out.events.push_back({tr.id, TrackEventKind::Appeared});
    }
    m_previous_labels = labels.clone();
    m_previous_ids = out.id_of_label;
}

std::vector<char> Tracker::previous_established() const {
    std::unordered_map<int, int> seen;
    for (const Track& t : m_tracks)
        seen[t.id] = t.scans_seen;
    std::vector<char> out(m_previous_ids.size(), 0);
    for (size_t label = 1; label < m_previous_ids.size(); ++label) {
        const auto it = seen.find(m_previous_ids[label]);
        out[label] = it != seen.end() && it->second >= 2;
    }
    return out;
}

// A track takes this scan's cap.
void Tracker::claim(Track& track, const CapMeasurement& cap, TrackUpdate& out) const {
    track.centre_mm = {cap.x_mm, cap.y_mm};
    track.diameter_mm = cap.diameter_mm;
    track.last_seen_scan = m_scan;
    ++track.scans_seen;
    track.missed = 0;
    track.state = TrackState::Growing;
    out.id_of_label[static_cast<size_t>(cap.label)] = track.id;
}

} // namespace capwatch::pipeline
