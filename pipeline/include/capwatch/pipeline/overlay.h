#pragma once
// The overlay people look at: the mosaic with every cap's outline and id.

#include <opencv2/core.hpp>

#include <vector>

namespace capwatch::pipeline {

// `labels` CV_32S or CV_16U on the mosaic's raster; `ids[l - 1]` is the id
// drawn for label l (empty: the label itself).
cv::Mat draw_overlay(const cv::Mat& rgb, const cv::Mat& labels, const std::vector<int>& ids = {});

} // namespace capwatch::pipeline
