#pragma once
// One scan from frames in memory to a scan export: stitch, segment, measure.
// Shared by `capwatch segment`, the bench and (later) replay and the daemon.

#include "capwatch/daemon/config.h"
#include "capwatch/pipeline/segment.h"
#include "capwatch/pipeline/stitch.h"
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/scan_export.h"

#include <vector>

namespace capwatch::app {

struct ProcessedScan {
    pipeline::Mosaic mosaic;
    pipeline::Segmentation segmentation;
    storage::ScanExport exported;   // labels with ids 1..N in segmentation order (no tracking yet)
};

// `load_ms`: how long reading the frames took, reported apart.
ProcessedScan process_scan(const storage::ScanInfo& scan, const std::vector<pipeline::Frame>& frames,
                           const pipeline::PinholeCamera& camera, const pipeline::BedRegion& region,
                           const Config& config, double load_ms);

// The export's mushroom record of a measured cap.
storage::ExportMushroom to_export(const pipeline::CapMeasurement& cap, int id);

} // namespace capwatch::app
