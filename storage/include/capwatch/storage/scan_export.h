#pragma once
// Scan exports on disk, as ../shared/capture-format.md defines them:
//
//     <export>/<scan_id>/labels.png   16-bit, 0 = compost, else the mushroom id
//     <export>/<scan_id>/scan.json    format capwatch-scan/1
//     <export>/<scan_id>/mosaic.png   the stitched RGB mosaic, same size
//     <export>/<scan_id>/overlay.jpg  outlines and ids, for people
//     <export>/<scan_id>/stitch.json  beyond the contract: pair matches, the rig solve
//
// The writer builds the scan folder under a hidden name and renames it into
// place (replacing an older export of the same scan), so a reader never sees
// half an export. The reader validates every field and throws FormatError
// naming the file and the field.

#include "capwatch/storage/capture_set.h"

#include <opencv2/core.hpp>

#include <filesystem>
#include <functional>
#include <string>
#include <utility>
#include <vector>

namespace capwatch::storage {

inline constexpr const char* kScanExportFormat = "capwatch-scan/1";

struct ExportMushroom {
    int id = 0;                   // as in labels.png and the growth database
    double x_mm = 0, y_mm = 0;    // cap centre, bed coordinates
    double cap_diameter_mm = 0;
    double cap_height_mm = 0;
    double area_mm2 = 0;          // visible area
    std::string state = "growing";
    // Beyond the contract's fields (readers that do not know them skip them).
    double visible_diameter_mm = 0;
    double feret_mm = 0;
    double circularity = 0;
    double flatness = 0;
    double hidden_share = 0;
    // The cap's compact outline: radii in mm around (x_mm, y_mm), sector k
    // centred on (k + 0.5) * 360 / n degrees from +x towards +y.
    std::vector<double> outline_radius_mm;
};

struct ScanExport {
    std::string scan_id;
    std::string started_at;                  // ISO 8601 UTC
    RasterInfo raster;                       // maps labels.png and mosaic.png to bed mm
    std::vector<ExportMushroom> mushrooms;
    std::vector<int> harvested_ids;          // beyond the contract: ids the tracker saw picked since the last scan
    std::vector<std::pair<std::string, double>> timing_ms; // load, stitch, segment, track, store, total
    std::vector<std::string> warnings;
    cv::Mat labels;   // CV_16UC1
    cv::Mat mosaic;   // CV_8UC3, same size
    cv::Mat overlay;  // CV_8UC3, same size
    std::string stitch_report; // beyond the contract: stitch.json (how the frames were put together), when set

    // timing_ms by name: 0 when absent; set() adds or replaces.
    double timing(const std::string& name) const;
    void set_timing(const std::string& name, double ms);
};

// The scan.json text of an export.
std::string scan_json(const ScanExport& scan);

// Writes <root>/<scan_id>/ whole; an older export of that scan is replaced.
// The images are written first, then `before_commit` runs (the database
// transaction of the scan: the export then never names a scan the database
// lacks), then scan.json, and the folder is moved into place. The time of
// the images and `before_commit` is recorded in scan.json as
// timing_ms.store, and timing_ms.total becomes stitch + segment + track +
// store (the contract's processing time; load is reported apart). If
// `before_commit` throws, nothing is left behind.
void write_scan_export(const std::filesystem::path& root, const ScanExport& scan,
                       const std::function<void()>& before_commit = {});

// Reads and validates one export folder <root>/<scan_id>. `with_images`:
// also mosaic.png (labels.png is always read).
ScanExport read_scan_export(const std::filesystem::path& scan_dir, bool with_images = false);

// A field quoted for CSV when it holds a comma, a quote or a newline.
std::string csv_field(const std::string& text);

// Scan ids with an export folder under `root`, in increasing order.
std::vector<std::string> exported_scan_ids(const std::filesystem::path& root);

} // namespace capwatch::storage
