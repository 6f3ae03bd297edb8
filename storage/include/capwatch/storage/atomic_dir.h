#pragma once
// Output that appears whole or not at all: files are written into a staging
// folder beside the target and renamed into place only once all of them are
// written, so a failure (bad input found late, full disk) leaves no partial
// output behind.

#include "capwatch/storage/errors.h"

#include <opencv2/core.hpp>

#include <filesystem>
#include <string>
#include <vector>

namespace capwatch::storage {

class StagedOutput {
public:
    // `target` is the folder the files end up in (created if missing).
    explicit StagedOutput(std::filesystem::path target);
    ~StagedOutput(); // removes the staging folder unless committed
    StagedOutput(const StagedOutput&) = delete;
    StagedOutput& operator=(const StagedOutput&) = delete;

    const std::filesystem::path& staging() const { return m_staging; }
    void write_text(const std::string& name, const std::string& text);
    // PNG (lossless) or JPEG by the name's extension; throws IoError.
    void write_image(const std::string& name, const cv::Mat& image);
    // Moves every staged file into the target (each by rename).
    void commit();

private:
    std::filesystem::path m_target;
    std::filesystem::path m_staging;
    std::vector<std::string> m_names;
};

// A folder built under a hidden name beside its final place and renamed to
// it whole by commit(); removed with its contents if never committed.
class StagedDir {
public:
    explicit StagedDir(std::filesystem::path final_path);
    ~StagedDir();
    StagedDir(const StagedDir&) = delete;
    StagedDir& operator=(const StagedDir&) = delete;

    const std::filesystem::path& path() const { return m_staging; }
    void commit(); // throws IoError if the final folder exists or the rename fails
    // Replaces an existing final folder: the old one is moved aside, the new
    // one renamed in, then the old one removed (a reader sees old or new).
    void commit_replacing();

private:
    std::filesystem::path m_final;
    std::filesystem::path m_staging;
    bool m_committed = false;
};

// Plain writes that throw IoError naming the file.
void write_text_file(const std::filesystem::path& file, const std::string& text);
void write_image_file(const std::filesystem::path& file, const cv::Mat& image);

} // namespace capwatch::storage
