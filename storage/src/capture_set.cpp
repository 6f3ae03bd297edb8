#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/crash_point.h"

#include "capwatch/storage/atomic_dir.h"
#include "image_files.h"
#include "capwatch/storage/yaml_fields.h"

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <regex>
#include <sstream>

namespace capwatch::storage {
namespace fs = std::filesystem;
using detail::read_image;

namespace {

std::string num(double v) {
    // Shortest text that reads back to the same double in practice (%.10g),
    // keeping a decimal point so YAML readers see a float.
    char buf[64];
    std::snprintf(buf, sizeof buf, "%.10g", v);
    std::string s = buf;
    if (s.find_first_of(".eEn") == std::string::npos)
        s += ".0";
    return s;
}

std::string quoted(const std::string& s) {
    std::string out = "\"";
    for (char c : s) {
        if (c == '"' || c == '\\')
            out += '\\';
        if (c == '\n') {
            out += "\\n";
            continue;
        }
        out += c;
    }
    return out + "\"";
}

CaptureInfo parse_capture(const YamlMap& y) {
    const std::string format = y.string("format");
    if (format != kCaptureFormat)
        y.fail("format", std::string("expected '") + kCaptureFormat + "', got '" + format + "'");
    CaptureInfo info;
    info.description = y.string("description", "");
    const YamlMap cam = y.map("camera");
    info.camera.width = cam.integer("width", 16, 16384);
    info.camera.height = cam.integer("height", 16, 16384);
    info.camera.fx = cam.number("fx", 1.0, 1e5);
    info.camera.fy = cam.number("fy", 1.0, 1e5);
    info.camera.cx = cam.number("cx", 0.0, info.camera.width);
    info.camera.cy = cam.number("cy", 0.0, info.camera.height);
    info.camera.depth_unit_mm = cam.number("depth_unit_mm", 1e-4, 100.0);
    info.camera.height_mm = cam.number("height_mm", 10.0, 1e5);
    const YamlMap bed = y.map("bed");
    info.bed.x_min_mm = bed.number("x_min_mm", -1e5, 1e5);
    info.bed.x_max_mm = bed.number("x_max_mm", info.bed.x_min_mm + 1.0, 1e5);
    info.bed.y_min_mm = bed.number("y_min_mm", -1e5, 1e5);
    info.bed.y_max_mm = bed.number("y_max_mm", info.bed.y_min_mm + 1.0, 1e5);
    return info;
}

bool safe_file_name(const std::string& name) {
    return !name.empty() && name.find('/') == std::string::npos && name != "." && name != "..";
}

} // namespace

bool is_scan_id(const std::string& name) {
    return !name.empty() && name.size() <= 18 &&
           std::all_of(name.begin(), name.end(), [](unsigned char c) { return std::isdigit(c); });
}

bool is_utc_timestamp(const std::string& text) {
    static const std::regex re(R"(^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d{1,9})?Z$)");
    return std::regex_match(text, re);
}

std::string scan_id_of(long long sequence) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%06lld", sequence);
    return buf;
}

CaptureSet CaptureSet::open(const fs::path& dir) {
    const fs::path file = dir / "capture.yaml";
    std::error_code ec;
    if (!fs::is_regular_file(file, ec))
        throw FormatError(file.string() + ": missing: not a capture set");
    CaptureSet set;
    set.m_root = dir;
    const YamlMap y = YamlMap::load_file(file);
    set.m_info = parse_capture(y);
    return set;
}

CaptureSet CaptureSet::open_scan_dir(const fs::path& scan_dir, std::string& scan_id) {
    const fs::path clean = scan_dir.lexically_normal();
    const fs::path dir = clean.filename().empty() ? clean.parent_path() : clean;
    scan_id = dir.filename().string();
    if (!is_scan_id(scan_id) || dir.parent_path().filename() != "scans")
        throw FormatError(scan_dir.string() + ": not a scan folder (expected <set>/scans/<scan_id>)");
    return open(dir.parent_path().parent_path());
}

std::vector<std::string> CaptureSet::scan_ids() const {
    std::vector<std::string> ids;
    std::error_code ec;
    const fs::path scans = m_root / "scans";
    if (!fs::is_directory(scans, ec))
        return ids;
    for (const auto& entry : fs::directory_iterator(scans, ec))
        if (entry.is_directory() && is_scan_id(entry.path().filename().string()))
            ids.push_back(entry.path().filename().string());
    // Numeric order, so that "1000000" follows "999999" whatever the padding.
    std::sort(ids.begin(), ids.end(), [](const std::string& a, const std::string& b) {
        return std::stoll(a) != std::stoll(b) ? std::stoll(a) < std::stoll(b) : a < b;
    });
    return ids;
}

fs::path CaptureSet::scan_dir(const std::string& scan_id) const { return m_root / "scans" / scan_id; }

ScanInfo CaptureSet::read_scan(const std::string& scan_id) const {
    const fs::path file = scan_dir(scan_id) / "scan.yaml";
    std::error_code ec;
    if (!fs::is_regular_file(file, ec))
        throw FormatError(file.string() + ": missing");
    const YamlMap y = YamlMap::load_file(file);
    ScanInfo scan;
    scan.scan_id = y.string("scan_id");
    if (scan.scan_id != scan_id)
        y.fail("scan_id", "is '" + scan.scan_id + "' but the folder is '" + scan_id + "'");
    scan.started_at = y.string("started_at");
    if (!is_utc_timestamp(scan.started_at))
        y.fail("started_at", "expected an ISO 8601 UTC time like 2025-03-18T08:00:00Z, got '" + scan.started_at + "'");
    const auto frames = y.list_of_maps("frames");
    if (frames.empty())
        y.fail("frames", "the scan has no frames");
    for (size_t i = 0; i < frames.size(); ++i) {
        const YamlMap& f = frames[i];
        FrameInfo fi;
        fi.index = f.integer("index", 0, 9999);
        if (fi.index != static_cast<int>(i))
            f.fail("index", "expected " + std::to_string(i) + " (frames are listed in order)");
        fi.rail_mm = f.number("rail_mm", -1e5, 1e5);
        if (i > 0 && !(fi.rail_mm > scan.frames.back().rail_mm))
            f.fail("rail_mm", "frames must be listed in rail order (increasing rail_mm)");
        fi.captured_at = f.string("captured_at");
        if (!is_utc_timestamp(fi.captured_at))
            f.fail("captured_at", "expected an ISO 8601 UTC time, got '" + fi.captured_at + "'");
        fi.rgb = f.string("rgb");
        fi.depth = f.string("depth");
        if (!safe_file_name(fi.rgb))
            f.fail("rgb", "expected a file name inside the scan folder");
        if (!safe_file_name(fi.depth))
            f.fail("depth", "expected a file name inside the scan folder");
        scan.frames.push_back(fi);
    }
    return scan;
}

FrameImages CaptureSet::load_frame(const ScanInfo& scan, size_t frame) const {
    const FrameInfo& fi = scan.frames.at(frame);
    const fs::path dir = scan_dir(scan.scan_id);
    const CameraInfo& c = m_info.camera;
    FrameImages out;
    out.rgb = read_image(dir / fi.rgb, CV_8UC3, c.width, c.height, "RGB frame " + std::to_string(fi.index));
    out.depth = read_image(dir / fi.depth, CV_16UC1, c.width, c.height, "depth frame " + std::to_string(fi.index));
    return out;
}

bool CaptureSet::has_ground_truth(const std::string& scan_id) const {
    std::error_code ec;
    return fs::is_regular_file(scan_dir(scan_id) / "gt" / "gt.yaml", ec);
}

GroundTruth CaptureSet::read_ground_truth(const std::string& scan_id) const {
    const fs::path dir = scan_dir(scan_id) / "gt";
    const YamlMap y = YamlMap::load_file(dir / "gt.yaml");
    GroundTruth gt;
    const YamlMap r = y.map("raster");
    gt.raster.x0_mm = r.number("x0_mm", -1e5, 1e5);
    gt.raster.y0_mm = r.number("y0_mm", -1e5, 1e5);
    gt.raster.mm_per_px_x = r.number("mm_per_px_x", 1e-3, 1e3);
    gt.raster.mm_per_px_y = r.number("mm_per_px_y", 1e-3, 1e3);
    for (const YamlMap& m : y.list_of_maps("mushrooms")) {
        GtMushroom g;
        g.id = m.integer("id", 1, 65535);
        g.x_mm = m.number("x_mm", -1e5, 1e5);
        g.y_mm = m.number("y_mm", -1e5, 1e5);
        g.cap_diameter_mm = m.number("cap_diameter_mm", 0.0, 1000.0);
        g.cap_height_mm = m.number("cap_height_mm", -100.0, 1000.0);
        gt.mushrooms.push_back(g);
    }
    gt.harvested_ids = y.integer_list("harvested_ids", 1, 65535);
    gt.labels = read_image(dir / "labels.png", CV_16UC1, 0, 0, "ground-truth labels");
    return gt;
}

std::string capture_yaml(const CaptureInfo& info) {
    std::ostringstream o;
    const CameraInfo& c = info.camera;
    o << "format: " << kCaptureFormat << "\n"
      << "description: " << quoted(info.description) << "\n"
      << "camera:\n"
      << "  width: " << c.width << "\n  height: " << c.height << "\n"
      << "  fx: " << num(c.fx) << "\n  fy: " << num(c.fy) << "\n"
      << "  cx: " << num(c.cx) << "\n  cy: " << num(c.cy) << "\n"
      << "  depth_unit_mm: " << num(c.depth_unit_mm) << "\n"
      << "  height_mm: " << num(c.height_mm) << "\n"
      << "bed:\n"
      << "  x_min_mm: " << num(info.bed.x_min_mm) << "\n  x_max_mm: " << num(info.bed.x_max_mm) << "\n"
      << "  y_min_mm: " << num(info.bed.y_min_mm) << "\n  y_max_mm: " << num(info.bed.y_max_mm) << "\n";
    return o.str();
}

std::string scan_yaml(const ScanInfo& scan) {
    std::ostringstream o;
    o << "scan_id: " << quoted(scan.scan_id) << "\n"
      << "started_at: " << quoted(scan.started_at) << "\n"
      << "frames:\n";
    for (const FrameInfo& f : scan.frames)
        o << "  - index: " << f.index << "\n"
          << "    rail_mm: " << num(f.rail_mm) << "\n"
          << "    captured_at: " << quoted(f.captured_at) << "\n"
          << "    rgb: " << f.rgb << "\n"
          << "    depth: " << f.depth << "\n";
    return o.str();
}

std::string gt_yaml(const GroundTruth& gt) {
    std::ostringstream o;
    o << "raster: {x0_mm: " << num(gt.raster.x0_mm) << ", y0_mm: " << num(gt.raster.y0_mm)
      << ", mm_per_px_x: " << num(gt.raster.mm_per_px_x) << ", mm_per_px_y: " << num(gt.raster.mm_per_px_y) << "}\n";
    o << "mushrooms:" << (gt.mushrooms.empty() ? " []\n" : "\n");
    for (const GtMushroom& m : gt.mushrooms)
        o << "  - id: " << m.id << "\n"
          << "    x_mm: " << num(m.x_mm) << "\n"
          << "    y_mm: " << num(m.y_mm) << "\n"
          << "    cap_diameter_mm: " << num(m.cap_diameter_mm) << "\n"
          << "    cap_height_mm: " << num(m.cap_height_mm) << "\n";
    o << "harvested_ids: [";
    for (size_t i = 0; i < gt.harvested_ids.size(); ++i)
        o << (i ? ", " : "") << gt.harvested_ids[i];
    o << "]\n";
    return o.str();
}

CaptureSetWriter CaptureSetWriter::create(const fs::path& dir, const CaptureInfo& info) {
    std::error_code ec;
    if (fs::exists(dir / "capture.yaml", ec))
        throw IoError((dir / "capture.yaml").string() + ": a capture set is already there; choose another folder");
    fs::create_directories(dir / "scans", ec);
    if (ec)
        throw IoError(dir.string() + ": cannot create folder: " + ec.message());
    StagedOutput out(dir);
    out.write_text("capture.yaml", capture_yaml(info));
    out.commit();
    return CaptureSetWriter(dir, info);
}

FrameInfo frame_info(int index, double rail_mm, std::string captured_at) {
    FrameInfo fi;
    fi.index = index;
    fi.rail_mm = rail_mm;
    fi.captured_at = std::move(captured_at);
    char name[32];
    std::snprintf(name, sizeof name, "%02d.rgb.png", index);
    fi.rgb = name;
    std::snprintf(name, sizeof name, "%02d.depth.png", index);
    fi.depth = name;
    return fi;
}

CaptureSetWriter CaptureSetWriter::open_or_create(const fs::path& dir, const CaptureInfo& info) {
    std::error_code ec;
    if (!fs::exists(dir / "capture.yaml", ec))
        return create(dir, info);
    const CaptureSet existing = CaptureSet::open(dir);
    if (capture_yaml(existing.info()) != capture_yaml(info))
        throw IoError((dir / "capture.yaml").string() +
                      ": this capture set was taken with another camera or bed; move the folder away to start a new one");
    return CaptureSetWriter(dir, info);
}

void CaptureSetWriter::write_scan(const ScanInfo& scan, const std::vector<FrameImages>& frames,
                                  const std::optional<GroundTruth>& ground_truth) const {
    if (!is_scan_id(scan.scan_id))
        throw std::invalid_argument("write_scan: bad scan id '" + scan.scan_id + "'");
    if (frames.size() != scan.frames.size())
        throw std::invalid_argument("write_scan: frame count differs from the scan's frame list");
    const fs::path final_dir = m_root / "scans" / scan.scan_id;
    std::error_code ec;
    if (fs::exists(final_dir, ec))
        throw IoError(final_dir.string() + ": scan already exists");
    StagedDir staged(final_dir);
    for (size_t i = 0; i < frames.size(); ++i) {
        write_image_file(staged.path() / scan.frames[i].rgb, frames[i].rgb);
        write_image_file(staged.path() / scan.frames[i].depth, frames[i].depth);
        crash_point("raw.frame");
    }
    write_text_file(staged.path() / "scan.yaml", scan_yaml(scan));
    if (ground_truth) {
        fs::create_directory(staged.path() / "gt", ec);
        if (ec)
            throw IoError((staged.path() / "gt").string() + ": cannot create folder: " + ec.message());
        write_image_file(staged.path() / "gt" / "labels.png", ground_truth->labels);
        write_text_file(staged.path() / "gt" / "gt.yaml", gt_yaml(*ground_truth));
    }
    staged.commit();
    crash_point("raw.done");
}

} // namespace capwatch::storage
