#pragma once
// Linking each scan's caps to the mushrooms of earlier scans.
//
// Two methods, chosen by TrackConfig::method:
//
//  * IouHungarian, the paper's (Sec. 2.4): mask IoU between the previous
//    scan's instances and this scan's, a one-to-one assignment maximising
//    the total IoU, kept only at IoU >= min_iou. Unmatched old tracks go
//    inactive and end after max_missed_scans; they are not matched again.
//
//  * Bed (default): mushrooms do not move. Caps are associated in bed
//    coordinates with every track seen in the last max_missed_scans scans,
//    by centre distance within a gate that grows with the cap, and by size
//    (a cap does not shrink), and with last scan's tracks also by mask IoU. So a cap one scan misses is re-claimed when
//    it shows again. A track that vanishes at picking size while most of
//    its neighbours stay is called harvested at once; one that vanishes
//    with its neighbours (a dark frame, a stitch gap) is only missing.
//
// Pure: no clock, no files. The daemon keeps the Tracker across scans and
// stores what update() reports.

#include "capwatch/pipeline/assignment.h"
#include "capwatch/pipeline/segment.h"

#include <opencv2/core.hpp>

#include <vector>

namespace capwatch::pipeline {

enum class TrackMethod { Bed, IouHungarian };

struct TrackConfig {
    TrackMethod method = TrackMethod::Bed;
    double min_iou = 0.1;            // the paper's tau
    double gate_mm = 6.0;            // bed: centres this close (plus gate_share of the diameter) ...
    double gate_share = 0.25;        //   ... may be one mushroom
    double max_shrink_mm = 6.0;      // bed: a cap's diameter does not fall by more than this ...
    double max_growth_mm = 8.0;      //   ... nor rise by more than this since it was last seen
    int max_missed_scans = 6;        // a track unseen this many scans ends (lost or harvested)
    double pick_diameter_mm = 35.0;  // a cap this big that vanishes was picked ...
    double neighbour_radius_mm = 80.0; //   ... unless most tracks within this vanished with it
};

enum class TrackState { Growing, Missing, Harvested, Lost };

enum class TrackEventKind { Appeared, Harvested, Missing, Lost, Refound };

struct TrackEvent {
    int id = 0;
    TrackEventKind kind = TrackEventKind::Appeared;
};

struct Track {
    int id = 0;
    TrackState state = TrackState::Growing;
    cv::Point2d centre_mm;   // last seen
    double diameter_mm = 0;  // last seen
    int last_seen_scan = 0;  // update() count when last seen
    int missed = 0;          // scans since then
    int scans_seen = 0;      // scans it was found in (restored tracks: 0, unknown)
};

struct TrackUpdate {
    std::vector<int> id_of_label;   // index = label (0 unused)
    std::vector<TrackEvent> events; // appeared, harvested, missing, lost, refound this scan
};

class Tracker {
public:
    explicit Tracker(TrackConfig config = {}, int next_id = 1);

    // Ids for the caps of one scan: `labels` CV_32S 1..N on the mosaic
    // raster, `caps[i]` the measurements of label i + 1.
    TrackUpdate update(const cv::Mat& labels, const std::vector<CapMeasurement>& caps);

    // Tracks still open (growing, missing, or harvested and re-claimable).
    const std::vector<Track>& tracks() const { return m_tracks; }
    int next_id() const { return m_next_id; }
    // The last scan's labels (CV_32S; empty before the first update):
    // split_by_previous() takes its caps apart where this scan merged them.
    const cv::Mat& previous_labels() const { return m_previous_labels; }
    // Per label of previous_labels(): 1 where its track had been found in
    // two scans or more by then (a piece of a one-scan over-split has not).
    std::vector<char> previous_established() const;
    const TrackConfig& config() const { return m_config; }
    // Restores a track (from the growth database) before the first update().
    void restore(const Track& track);

private:
    TrackUpdate update_bed(const cv::Mat& labels, const std::vector<CapMeasurement>& caps);
    std::vector<WeightedEdge> iou_edges(const cv::Mat& labels, size_t cap_count) const;
    TrackUpdate update_iou(const cv::Mat& labels, const std::vector<CapMeasurement>& caps);
    void close_unmatched(const std::vector<char>& matched, TrackUpdate& out);
    void open_new_tracks(const cv::Mat& labels, const std::vector<CapMeasurement>& caps,
                         const std::vector<char>& cap_matched, TrackUpdate& out);
    void claim(Track& track, const CapMeasurement& cap, TrackUpdate& out) const;

    TrackConfig m_config;
    int m_next_id = 1;
    int m_scan = 0;
    std::vector<Track> m_tracks;
    cv::Mat m_previous_labels;          // IouHungarian: last scan's labels ...
    std::vector<int> m_previous_ids;    //   ... and the track id of each
};

const char* to_string(TrackState state);
const char* to_string(TrackEventKind kind);

} // namespace capwatch::pipeline
