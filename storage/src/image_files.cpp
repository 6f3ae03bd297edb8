#include "image_files.h"

#include <opencv2/imgcodecs.hpp>

namespace capwatch::storage::detail {
namespace fs = std::filesystem;

namespace {

const char* depth_name(int depth) {
    switch (depth) {
    case CV_8U: return "8-bit unsigned";
    case CV_8S: return "8-bit signed";
    case CV_16U: return "16-bit unsigned";
    case CV_16S: return "16-bit signed";
    case CV_32F: return "32-bit float";
    default: return "unusual";
    }
}

} // namespace

cv::Mat read_image(const fs::path& file, int want_type, int width, int height, const std::string& what) {
    std::error_code ec;
    if (!fs::is_regular_file(file, ec))
        throw FormatError(file.string() + ": " + what + " is missing");
    cv::Mat img;
    try {
        img = cv::imread(file.string(), cv::IMREAD_UNCHANGED);
    } catch (const cv::Exception&) {
        img.release();
    }
    if (img.empty())
        throw FormatError(file.string() + ": " + what + " cannot be decoded (truncated or not a PNG)");
    if (img.depth() != CV_MAT_DEPTH(want_type) || img.channels() != CV_MAT_CN(want_type))
        throw FormatError(file.string() + ": " + what + " is " + depth_name(img.depth()) + " with " +
                          std::to_string(img.channels()) + " channel(s); expected " +
                          depth_name(CV_MAT_DEPTH(want_type)) + " with " + std::to_string(CV_MAT_CN(want_type)) +
                          " channel(s)");
    if (width > 0 && (img.cols != width || img.rows != height))
        throw FormatError(file.string() + ": " + what + " is " + std::to_string(img.cols) + "x" +
                          std::to_string(img.rows) + "; expected " + std::to_string(width) + "x" +
                          std::to_string(height) + " (capture.yaml camera)");
    return img;
}

} // namespace capwatch::storage::detail
