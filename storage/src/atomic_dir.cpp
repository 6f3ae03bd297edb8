#include "capwatch/storage/atomic_dir.h"

#include <opencv2/imgcodecs.hpp>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <random>
#include <system_error>

#include <fcntl.h>
#include <unistd.h>

namespace capwatch::storage {
namespace fs = std::filesystem;

StagedOutput::StagedOutput(fs::path target) : m_target(std::move(target)) {
    std::error_code ec;
    fs::create_directories(m_target, ec);
    if (ec)
        throw IoError(m_target.string() + ": cannot create folder: " + ec.message());
    std::random_device rd;
    m_staging = m_target / (".staging-" + std::to_string(rd()));
    fs::create_directory(m_staging, ec);
    if (ec)
        throw IoError(m_staging.string() + ": cannot create folder: " + ec.message());
}

StagedOutput::~StagedOutput() {
    std::error_code ec;
    fs::remove_all(m_staging, ec); // best effort; never throws
}

void StagedOutput::write_text(const std::string& name, const std::string& text) {
    write_text_file(m_staging / name, text);
    m_names.push_back(name);
}

void StagedOutput::write_image(const std::string& name, const cv::Mat& image) {
    write_image_file(m_staging / name, image);
    m_names.push_back(name);
}

void sync_path(const fs::path& p) {
    const int fd = ::open(p.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0)
        throw IoError(p.string() + ": cannot open to sync: " + std::strerror(errno));
    const int rc = ::fsync(fd);
    const int err = errno;
    ::close(fd);
    if (rc != 0)
        throw IoError(p.string() + ": fsync failed: " + std::strerror(err));
}

namespace {
// Every regular file below `dir`, then each folder from the deepest up, so
// a folder's entries are on disk before the entry that names it.
void sync_tree(const fs::path& dir) {
    std::vector<fs::path> dirs{dir};
    for (const auto& e : fs::recursive_directory_iterator(dir)) {
        if (e.is_directory())
            dirs.push_back(e.path());
        else if (e.is_regular_file())
            sync_path(e.path());
    }
    for (auto it = dirs.rbegin(); it != dirs.rend(); ++it)
        sync_path(*it);
}
} // namespace

void write_text_file(const fs::path& p, const std::string& text) {
    std::ofstream out(p, std::ios::binary | std::ios::trunc);
    out << text;
    out.close();
    if (!out)
        throw IoError(p.string() + ": cannot write");
}

void write_image_file(const fs::path& p, const cv::Mat& image) {
    std::vector<int> params;
    const std::string ext = p.extension().string();
    // These files are written every scan. OpenCV's fast path (the Sub
    // filter, zlib level 1) runs only when no compression level is given.
    // Measured against level 1 with adaptive filters: a 580x1200 mosaic with
    // Huffman coding alone in 22 ms instead of 51 for 4 % more bytes (a
    // frame: 26 ms instead of 65, 7 % fewer bytes); labels, long runs of one
    // id, with Z_RLE in 4.7 ms instead of 12 and 13 % smaller (a depth
    // frame: 19 ms instead of 41, 2 % smaller).
    if (ext == ".png")
        params = {cv::IMWRITE_PNG_STRATEGY,
                  image.channels() == 1 ? cv::IMWRITE_PNG_STRATEGY_RLE : cv::IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY};
    else if (ext == ".jpg" || ext == ".jpeg")
        params = {cv::IMWRITE_JPEG_QUALITY, 90};
    bool ok = false;
    try {
        ok = cv::imwrite(p.string(), image, params);
    } catch (const cv::Exception& e) {
        throw IoError(p.string() + ": cannot write image: " + e.what());
    }
    if (!ok)
        throw IoError(p.string() + ": cannot write image");
}

void StagedOutput::commit() {
    for (const auto& name : m_names)
        sync_path(m_staging / name);
    for (const auto& name : m_names) {
        std::error_code ec;
        fs::rename(m_staging / name, m_target / name, ec);
        if (ec)
            throw IoError((m_target / name).string() + ": cannot move into place: " + ec.message());
    }
    sync_path(m_target);
}

StagedDir::StagedDir(fs::path final_path) : m_final(std::move(final_path)) {
    std::random_device rd;
    std::string name = ".";
    name += m_final.filename().string();
    name += ".partial-";
    name += std::to_string(rd());
    m_staging = m_final.parent_path() / name;
    std::error_code ec;
    fs::create_directories(m_staging, ec);
    if (ec)
        throw IoError(m_staging.string() + ": cannot create folder: " + ec.message());
}

StagedDir::~StagedDir() {
    if (m_committed)
        return;
    std::error_code ec;
    fs::remove_all(m_staging, ec);
}

void StagedDir::sync() const { sync_tree(m_staging); }

void StagedDir::commit() {
    std::error_code ec;
    if (fs::exists(m_final, ec))
        throw IoError(m_final.string() + ": already exists");
    sync();
    fs::rename(m_staging, m_final, ec);
    if (ec)
        throw IoError(m_final.string() + ": cannot move " + m_staging.string() + " into place: " + ec.message());
    m_committed = true;
    sync_path(m_final.parent_path());
}

void StagedDir::commit_replacing() {
    std::error_code ec;
    if (!fs::exists(m_final, ec)) {
        commit();
        return;
    }
    sync();
    const fs::path old = m_staging.string() + ".old";
    fs::rename(m_final, old, ec);
    if (ec)
        throw IoError(m_final.string() + ": cannot move the previous version aside: " + ec.message());
    fs::rename(m_staging, m_final, ec);
    if (ec) {
        std::error_code back;
        fs::rename(old, m_final, back); // put the previous version back
        throw IoError(m_final.string() + ": cannot move " + m_staging.string() + " into place: " + ec.message());
    }
    m_committed = true;
    sync_path(m_final.parent_path());
    fs::remove_all(old, ec);
}

} // namespace capwatch::storage
