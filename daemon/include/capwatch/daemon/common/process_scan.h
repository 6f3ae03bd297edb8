#pragma once
// One scan from frames in memory to a scan export: stitch, segment, measure.
// Shared by `capwatch segment`, the bench and (later) replay and the daemon.

#include "capwatch/daemon/common/config.h"
#include "capwatch/pipeline/segment.h"
#include "capwatch/pipeline/stitch.h"
#include "capwatch/pipeline/track.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/scan_export.h"

#include <string>
#include <vector>

namespace capwatch::app {

struct ProcessedScan {
    pipeline::Mosaic mosaic;
    pipeline::Segmentation segmentation;
    pipeline::TrackUpdate track;    // empty without a tracker
    storage::ScanExport exported;   // labels hold the tracker's ids (1..N in segmentation order without one)
    pipeline::ShadingShift shading; // correct_shading(): the light's pull measured this scan
    std::string geometry_concern;   // the rig gate's (pipeline::rig_concern): empty when the geometry is sound
};

// `load_ms`: how long reading the frames took, reported apart. With a
// `tracker`, caps get its ids and the export lists what it saw picked.
// `last_rig`, when given, is the previous scan's rig solve, judged against
// (pipeline::rig_concern) and replaced by this scan's when it solved.
ProcessedScan process_scan(const storage::ScanInfo& scan, const std::vector<pipeline::Frame>& frames,
                           const pipeline::PinholeCamera& camera, const pipeline::BedRegion& region,
                           const Config& config, double load_ms, pipeline::Tracker* tracker = nullptr,
                           pipeline::RigSolve* last_rig = nullptr);

// Decodes a scan's frames, `threads` at a time (<= 0: all cores).
std::vector<storage::FrameImages> load_frames(const storage::CaptureSet& set, const storage::ScanInfo& scan,
                                              int threads);

// The export's mushroom record of a measured cap.
storage::ExportMushroom to_export(const pipeline::CapMeasurement& cap, int id);

} // namespace capwatch::app
