#pragma once
// Capture sets on disk, exactly as ../shared/capture-format.md defines them:
//
//     <set>/capture.yaml
//     <set>/scans/<scan_id>/scan.yaml, NN.rgb.png, NN.depth.png, gt/{labels.png,gt.yaml}
//
// Readers validate every field and every image (size, channels, bit depth)
// and throw FormatError naming the file and the field. Writers stage each
// scan folder and rename it into place, so a reader never sees half a scan.

#include "capwatch/storage/errors.h"

#include <opencv2/core.hpp>

#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace capwatch::storage {

inline constexpr const char* kCaptureFormat = "capwatch-capture/1";

struct CameraInfo {
    int width = 1280, height = 720;
    double fx = 693.0, fy = 693.0, cx = 639.5, cy = 359.5;
    double depth_unit_mm = 0.1;
    double height_mm = 749.0;
};

struct BedInfo {
    double x_min_mm = -290.0, x_max_mm = 290.0, y_min_mm = -150.0, y_max_mm = 1050.0;
};

struct CaptureInfo {
    std::string description;
    CameraInfo camera;
    BedInfo bed;
};

struct FrameInfo {
    int index = 0;
    double rail_mm = 0.0;
    std::string captured_at;  // ISO 8601 UTC
    std::string rgb;          // file names inside the scan folder
    std::string depth;
};

// A frame entry with the usual file names, NN.rgb.png and NN.depth.png.
FrameInfo frame_info(int index, double rail_mm, std::string captured_at);

struct ScanInfo {
    std::string scan_id;      // zero-padded decimal
    std::string started_at;   // ISO 8601 UTC
    std::vector<FrameInfo> frames;
};

struct FrameImages {
    cv::Mat rgb;    // CV_8UC3
    cv::Mat depth;  // CV_16UC1
};

struct RasterInfo {
    double x0_mm = 0, y0_mm = 0, mm_per_px_x = 1, mm_per_px_y = 1;
};

struct GtMushroom {
    int id = 0;
    double x_mm = 0, y_mm = 0, cap_diameter_mm = 0, cap_height_mm = 0;
};

struct GroundTruth {
    RasterInfo raster;
    std::vector<GtMushroom> mushrooms;
    std::vector<int> harvested_ids;
    cv::Mat labels; // CV_16UC1
};

// True for "000001"-style names: decimal digits only.
bool is_scan_id(const std::string& name);
// True for "2025-03-18T08:00:01.250Z"-style UTC timestamps.
bool is_utc_timestamp(const std::string& text);
// Zero-padded scan id of a sequence number.
std::string scan_id_of(long long sequence);

class CaptureSet {
public:
    // Reads and validates <dir>/capture.yaml.
    static CaptureSet open(const std::filesystem::path& dir);
    // A scan folder <set>/scans/<id>: opens its capture set; `scan_id` gets the id.
    static CaptureSet open_scan_dir(const std::filesystem::path& scan_dir, std::string& scan_id);

    const std::filesystem::path& root() const { return m_root; }
    const CaptureInfo& info() const { return m_info; }

    // Scan ids present, in increasing order (staging folders are not scans).
    std::vector<std::string> scan_ids() const;
    std::filesystem::path scan_dir(const std::string& scan_id) const;
    ScanInfo read_scan(const std::string& scan_id) const;
    FrameImages load_frame(const ScanInfo& scan, size_t frame) const;
    bool has_ground_truth(const std::string& scan_id) const;
    GroundTruth read_ground_truth(const std::string& scan_id) const;

private:
    std::filesystem::path m_root;
    CaptureInfo m_info;
};

class CaptureSetWriter {
public:
    // Creates <dir>/capture.yaml; fails if `dir` already holds a capture set.
    static CaptureSetWriter create(const std::filesystem::path& dir, const CaptureInfo& info);
    // Adds to the capture set in `dir` when its capture.yaml says what `info`
    // says (same camera and bed); creates one when there is none. Throws
    // IoError naming the file when the set there was taken otherwise.
    static CaptureSetWriter open_or_create(const std::filesystem::path& dir, const CaptureInfo& info);

    // Writes one scan folder whole. `frames[i]` belongs to `scan.frames[i]`.
    void write_scan(const ScanInfo& scan, const std::vector<FrameImages>& frames,
                    const std::optional<GroundTruth>& ground_truth) const;

    const std::filesystem::path& root() const { return m_root; }

private:
    explicit CaptureSetWriter(std::filesystem::path root, CaptureInfo info)
        : m_root(std::move(root)), m_info(std::move(info)) {}
    std::filesystem::path m_root;
    CaptureInfo m_info;
};

// Text of the YAML files, for writers and tests.
std::string capture_yaml(const CaptureInfo& info);
std::string scan_yaml(const ScanInfo& scan);
std::string gt_yaml(const GroundTruth& gt);

} // namespace capwatch::storage
