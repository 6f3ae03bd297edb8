#include "capwatch/storage/scan_export.h"

#include "capwatch/storage/atomic_dir.h"
#include "capwatch/storage/crash_point.h"
#include "capwatch/storage/yaml_fields.h"
#include "image_files.h"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>

namespace capwatch::storage {
namespace fs = std::filesystem;
using Json = nlohmann::ordered_json;

namespace {

// Field access that names the file and the key path on every failure.
class JsonFields {
public:
    JsonFields(const Json& node, std::string file, std::string path)
        : m_node(node), m_file(std::move(file)), m_path(std::move(path)) {}

    [[noreturn]] void fail(const std::string& key, const std::string& message) const {
        throw FormatError(m_file + ": " + key_path(key) + ": " + message);
    }
    const Json& child(const std::string& key) const {
        if (!m_node.is_object())
            throw FormatError(m_file + ": " + (m_path.empty() ? "top level" : m_path) + ": expected an object");
        const auto it = m_node.find(key);
        if (it == m_node.end())
            fail(key, "missing");
        return *it;
    }
    double number(const std::string& key, double min, double max) const {
        const Json& v = child(key);
        if (!v.is_number())
            fail(key, "expected a number, got " + v.dump());
        const double d = v.get<double>();
        if (!std::isfinite(d) || d < min || d > max)
            fail(key, "expected a number in [" + trim(min) + ", " + trim(max) + "], got " + v.dump());
        return d;
    }
    int integer(const std::string& key, int min, int max) const {
        const Json& v = child(key);
        if (!v.is_number_integer() || v.get<long long>() < min || v.get<long long>() > max)
            fail(key, "expected an integer in [" + std::to_string(min) + ", " + std::to_string(max) + "], got " +
                          v.dump());
        return v.get<int>();
    }
    std::string string(const std::string& key) const {
        const Json& v = child(key);
        if (!v.is_string())
            fail(key, "expected a string, got " + v.dump());
        return v.get<std::string>();
    }
    JsonFields object(const std::string& key) const {
        const Json& v = child(key);
        if (!v.is_object())
            fail(key, "expected an object");
        return JsonFields(v, m_file, key_path(key));
    }
    std::vector<JsonFields> array_of_objects(const std::string& key) const {
        const Json& v = child(key);
        if (!v.is_array())
            fail(key, "expected an array");
        std::vector<JsonFields> out;
        for (size_t i = 0; i < v.size(); ++i) {
            const std::string path = key_path(key) + "[" + std::to_string(i) + "]";
            if (!v[i].is_object())
                throw FormatError(m_file + ": " + path + ": expected an object");
            out.emplace_back(v[i], m_file, path);
        }
        return out;
    }
    const Json& node() const { return m_node; }

private:
    static std::string trim(double v) {
        char buf[32];
        std::snprintf(buf, sizeof buf, "%g", v);
        return buf;
    }
    std::string key_path(const std::string& key) const { return m_path.empty() ? key : m_path + "." + key; }

    const Json& m_node;
    std::string m_file;
    std::string m_path;
};

Json raster_json(const RasterInfo& r) {
    return {{"x0_mm", r.x0_mm}, {"y0_mm", r.y0_mm}, {"mm_per_px_x", r.mm_per_px_x}, {"mm_per_px_y", r.mm_per_px_y}};
}

// Rounded for people reading the file; 0.001 mm is far below any error.
double round3(double v) { return std::round(v * 1000.0) / 1000.0; }

} // namespace

double ScanExport::timing(const std::string& name) const {
    for (const auto& [n, v] : timing_ms)
        if (n == name)
            return v;
    return 0.0;
}

void ScanExport::set_timing(const std::string& name, double ms) {
    for (auto& [n, v] : timing_ms)
        if (n == name) {
            v = ms;
            return;
        }
    timing_ms.emplace_back(name, ms);
}

std::string csv_field(const std::string& text) {
    if (text.find_first_of(",\"\n") == std::string::npos)
        return text;
    std::string out = "\"";
    for (const char c : text)
        out += c == '"' ? std::string("\"\"") : std::string(1, c);
    return out + "\"";
}

std::string scan_json(const ScanExport& scan) {
    Json j;
    j["format"] = kScanExportFormat;
    j["scan_id"] = scan.scan_id;
    j["started_at"] = scan.started_at;
    j["raster"] = raster_json(scan.raster);
    Json& list = j["mushrooms"] = Json::array();
    for (const ExportMushroom& m : scan.mushrooms) {
        Json outline = Json::array();
        for (const double r : m.outline_radius_mm)
            outline.push_back(std::round(r * 10.0) / 10.0);
        list.push_back({{"id", m.id},
                        {"x_mm", round3(m.x_mm)},
                        {"y_mm", round3(m.y_mm)},
                        {"cap_diameter_mm", round3(m.cap_diameter_mm)},
                        {"cap_height_mm", round3(m.cap_height_mm)},
                        {"area_mm2", round3(m.area_mm2)},
                        {"state", m.state},
                        {"visible_diameter_mm", round3(m.visible_diameter_mm)},
                        {"feret_mm", round3(m.feret_mm)},
                        {"circularity", round3(m.circularity)},
                        {"flatness", round3(m.flatness)},
                        {"hidden_share", round3(m.hidden_share)},
                        {"outline_radius_mm", std::move(outline)}});
    }
    j["harvested_ids"] = scan.harvested_ids;
    Json& timing = j["timing_ms"] = Json::object();
    for (const auto& [name, ms] : scan.timing_ms)
        timing[name] = round3(ms);
    if (!scan.warnings.empty())
        j["warnings"] = scan.warnings;
    return j.dump(2) + "\n";
}

void write_scan_export(const fs::path& root, const ScanExport& scan, const std::function<void()>& before_commit) {
    if (!is_scan_id(scan.scan_id))
        throw std::invalid_argument("scan export: '" + scan.scan_id + "' is not a scan id");
    if (scan.labels.type() != CV_16UC1 || scan.mosaic.type() != CV_8UC3 || scan.labels.size() != scan.mosaic.size())
        throw std::invalid_argument("scan export " + scan.scan_id +
                                    ": labels must be CV_16UC1 and the mosaic CV_8UC3 of the same size");
    std::error_code ec;
    fs::create_directories(root, ec);
    if (ec)
        throw IoError(root.string() + ": cannot create folder: " + ec.message());
    StagedDir dir(root / scan.scan_id);
    const auto t0 = std::chrono::steady_clock::now();
    write_image_file(dir.path() / "labels.png", scan.labels);
    write_image_file(dir.path() / "mosaic.png", scan.mosaic);
    write_image_file(dir.path() / "overlay.jpg", scan.overlay.empty() ? scan.mosaic : scan.overlay);
    if (!scan.stitch_report.empty())
        write_text_file(dir.path() / "stitch.json", scan.stitch_report);
    const auto timed_json = [&] {
        const double store_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        ScanExport timed = scan;
        timed.set_timing("store", store_ms);
        timed.set_timing("total", timed.timing("stitch") + timed.timing("segment") + timed.timing("track") + store_ms);
        return scan_json(timed);
    };
    // A two-phase commit with the database as the judge: the staged folder
    // is whole (scan.json last: its presence says the images beside it are
    // whole) before the transaction, so a crash after the commit leaves a
    // folder that recover_exports() moves into place, and a crash before it
    // one that it removes.
    // Synced before the commit: a power cut after it must find it whole.
    write_text_file(dir.path() / "scan.json", timed_json());
    dir.sync();
    crash_point("export.staged");
    if (before_commit) {
        before_commit();
        crash_point("db.committed");
        // The store time again, now with the transaction in it.
        write_text_file(dir.path() / "scan.json.new", timed_json());
        sync_path(dir.path() / "scan.json.new");
        fs::rename(dir.path() / "scan.json.new", dir.path() / "scan.json", ec);
        if (ec)
            throw IoError((dir.path() / "scan.json").string() + ": cannot replace: " + ec.message());
    }
    dir.commit_replacing();
    crash_point("export.done");
}

ScanExport read_scan_export(const fs::path& scan_dir, bool with_images) {
    const fs::path file = scan_dir / "scan.json";
    const std::string text = read_text_file(file);
    Json j;
    try {
        j = Json::parse(text);
    } catch (const Json::parse_error& e) {
        throw FormatError(file.string() + ": not JSON: byte " + std::to_string(e.byte) + ": " + e.what());
    }
    const JsonFields top(j, file.string(), "");
    ScanExport scan;
    const std::string format = top.string("format");
    if (format != kScanExportFormat)
        top.fail("format", std::string("expected \"") + kScanExportFormat + "\", got \"" + format + "\"");
    scan.scan_id = top.string("scan_id");
    if (!is_scan_id(scan.scan_id))
        top.fail("scan_id", "expected decimal digits, got \"" + scan.scan_id + "\"");
    if (scan.scan_id != scan_dir.filename().string())
        top.fail("scan_id", "\"" + scan.scan_id + "\" does not match its folder " + scan_dir.filename().string());
    scan.started_at = top.string("started_at");
    if (!is_utc_timestamp(scan.started_at))
        top.fail("started_at", "expected an ISO 8601 UTC time, got \"" + scan.started_at + "\"");
    const JsonFields r = top.object("raster");
    scan.raster.x0_mm = r.number("x0_mm", -1e6, 1e6);
    scan.raster.y0_mm = r.number("y0_mm", -1e6, 1e6);
    scan.raster.mm_per_px_x = r.number("mm_per_px_x", 1e-3, 1e3);
    scan.raster.mm_per_px_y = r.number("mm_per_px_y", 1e-3, 1e3);
    std::vector<int> seen;
    for (const JsonFields& m : top.array_of_objects("mushrooms")) {
        ExportMushroom e;
        e.id = m.integer("id", 1, 65535);
        if (std::find(seen.begin(), seen.end(), e.id) != seen.end())
            m.fail("id", std::to_string(e.id) + " appears twice");
        seen.push_back(e.id);
        e.x_mm = m.number("x_mm", -1e6, 1e6);
        e.y_mm = m.number("y_mm", -1e6, 1e6);
        e.cap_diameter_mm = m.number("cap_diameter_mm", 0.0, 1e4);
        e.cap_height_mm = m.number("cap_height_mm", -1e4, 1e4);
        e.area_mm2 = m.number("area_mm2", 0.0, 1e8);
        e.state = m.string("state");
        const Json& n = m.node();
        auto extra = [&](const char* key, double& out) {
            if (n.contains(key))
                out = m.number(key, -1e8, 1e8);
        };
        extra("visible_diameter_mm", e.visible_diameter_mm);
        extra("feret_mm", e.feret_mm);
        extra("circularity", e.circularity);
        extra("flatness", e.flatness);
        extra("hidden_share", e.hidden_share);
        if (n.contains("outline_radius_mm")) {
            const Json& o = n["outline_radius_mm"];
            if (!o.is_array())
                m.fail("outline_radius_mm", "expected an array of radii in mm");
            for (const Json& radius : o) {
                if (!radius.is_number() || radius.get<double>() < 0 || radius.get<double>() > 1e4)
                    m.fail("outline_radius_mm", "expected radii in [0, 10000] mm, got " + radius.dump());
                e.outline_radius_mm.push_back(radius.get<double>());
            }
        }
        scan.mushrooms.push_back(e);
    }
    if (j.contains("harvested_ids")) {
        const Json& h = j["harvested_ids"];
        if (!h.is_array())
            top.fail("harvested_ids", "expected an array of ids");
        for (const Json& id : h) {
            if (!id.is_number_integer() || id.get<long long>() < 1 || id.get<long long>() > 65535)
                top.fail("harvested_ids", "expected ids in [1, 65535], got " + id.dump());
            scan.harvested_ids.push_back(id.get<int>());
        }
    }
    const JsonFields timing = top.object("timing_ms");
    for (const auto& [name, value] : timing.node().items()) {
        if (!value.is_number())
            timing.fail(name, "expected a number, got " + value.dump());
        scan.timing_ms.emplace_back(name, value.get<double>());
    }
    scan.labels = detail::read_image(scan_dir / "labels.png", CV_16UC1, 0, 0, "labels");
    if (with_images) {
        scan.mosaic = detail::read_image(scan_dir / "mosaic.png", CV_8UC3, 0, 0, "mosaic");
        if (scan.mosaic.size() != scan.labels.size())
            throw FormatError((scan_dir / "mosaic.png").string() + ": mosaic is " + std::to_string(scan.mosaic.cols) +
                              "x" + std::to_string(scan.mosaic.rows) + "; labels.png is " +
                              std::to_string(scan.labels.cols) + "x" + std::to_string(scan.labels.rows));
    }
    return scan;
}

std::vector<std::string> exported_scan_ids(const fs::path& root) {
    std::vector<std::string> ids;
    std::error_code ec;
    if (!fs::is_directory(root, ec))
        throw FormatError(root.string() + ": not a folder");
    for (const auto& entry : fs::directory_iterator(root, ec))
        if (entry.is_directory() && is_scan_id(entry.path().filename().string()) &&
            fs::exists(entry.path() / "scan.json"))
            ids.push_back(entry.path().filename().string());
    std::sort(ids.begin(), ids.end(), [](const std::string& a, const std::string& b) {
        return std::stoll(a) != std::stoll(b) ? std::stoll(a) < std::stoll(b) : a < b;
    });
    return ids;
}

} // namespace capwatch::storage
