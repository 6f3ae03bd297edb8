// A capture set as another tool (or a half-copied SD card) may leave it:
// capture.yaml, a scan's scan.yaml and its first frame's RGB and depth
// PNGs, split out of one input at kPart. Reading it either succeeds or
// throws the storage layer's FormatError or IoError naming the file.
#include "capwatch/storage/capture_set.h"
#include "capwatch/storage/errors.h"

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <vector>

#include <unistd.h>

namespace {

constexpr std::string_view kPart = "\n--capwatch-fuzz--\n";

std::vector<std::string_view> parts(std::string_view in, size_t n) {
    std::vector<std::string_view> out;
    while (out.size() + 1 < n) {
        const size_t at = in.find(kPart);
        if (at == std::string_view::npos)
            break;
        out.push_back(in.substr(0, at));
        in.remove_prefix(at + kPart.size());
    }
    out.push_back(in);
    out.resize(n);
    return out;
}

void write(const std::filesystem::path& p, std::string_view bytes) {
    std::ofstream(p, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    namespace fs = std::filesystem;
    static const fs::path root = fs::temp_directory_path() / ("capwatch-fuzz-" + std::to_string(::getpid()));
    const auto p = parts(std::string_view(reinterpret_cast<const char*>(data), size), 4);
    std::error_code ec;
    fs::remove_all(root, ec);
    fs::create_directories(root / "scans" / "000001");
    write(root / "capture.yaml", p[0]);
    write(root / "scans" / "000001" / "scan.yaml", p[1]);
    write(root / "scans" / "000001" / "00.rgb.png", p[2]);
    write(root / "scans" / "000001" / "00.depth.png", p[3]);
    try {
        const auto set = capwatch::storage::CaptureSet::open(root);
        for (const auto& id : set.scan_ids()) {
            const auto scan = set.read_scan(id);
            if (!scan.frames.empty())
                (void)set.load_frame(scan, 0);
        }
    } catch (const capwatch::storage::FormatError&) {
    } catch (const capwatch::storage::IoError&) {
    }
    return 0;
}
