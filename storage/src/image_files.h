#pragma once
// Image reading shared by the capture-set and scan-export readers (private
// to storage/).
#include "capwatch/storage/errors.h"

#include <opencv2/core.hpp>

#include <filesystem>
#include <string>

namespace capwatch::storage::detail {

// Reads `file` and checks its type and (when width > 0) its size; throws
// FormatError naming the file, `what` it is, and what was expected.
cv::Mat read_image(const std::filesystem::path& file, int want_type, int width, int height, const std::string& what);

} // namespace capwatch::storage::detail
