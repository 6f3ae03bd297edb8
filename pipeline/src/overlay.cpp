#include "capwatch/pipeline/overlay.h"

#include <opencv2/imgproc.hpp>

#include <string>

namespace capwatch::pipeline {

cv::Mat draw_overlay(const cv::Mat& rgb, const cv::Mat& labels_in, const std::vector<int>& ids) {
    cv::Mat out = rgb.clone();
    if (out.empty() || labels_in.size() != rgb.size())
        return out;
    cv::Mat1i labels;
    labels_in.convertTo(labels, CV_32S);
    // Outlines: label changes between 4-neighbours, drawn on the inner side.
    const cv::Vec3b outline(40, 220, 255);
    for (int y = 0; y < labels.rows; ++y)
        for (int x = 0; x < labels.cols; ++x) {
            const int l = labels(y, x);
            if (!l)
                continue;
            const bool edge = x == 0 || y == 0 || x + 1 == labels.cols || y + 1 == labels.rows ||
                              labels(y, x - 1) != l || labels(y, x + 1) != l || labels(y - 1, x) != l ||
                              labels(y + 1, x) != l;
            if (edge)
                out.at<cv::Vec3b>(y, x) = outline;
        }
    // Ids at each label's centroid.
    double hi = 0;
    cv::minMaxLoc(labels, nullptr, &hi);
    const auto count = static_cast<size_t>(hi);
    std::vector<cv::Point2d> sum(count + 1);
    std::vector<int> area(count + 1, 0);
    for (int y = 0; y < labels.rows; ++y)
        for (int x = 0; x < labels.cols; ++x)
            if (const int l = labels(y, x); l > 0) {
                sum[static_cast<size_t>(l)] += cv::Point2d(x, y);
                ++area[static_cast<size_t>(l)];
            }
    for (size_t l = 1; l <= count; ++l) {
        if (!area[l])
            continue;
        const cv::Point2d c = sum[l] / area[l];
        const int id = l - 1 < ids.size() ? ids[l - 1] : static_cast<int>(l);
        const std::string text = std::to_string(id);
        int base = 0;
        const cv::Size ts = cv::getTextSize(text, cv::FONT_HERSHEY_PLAIN, 0.7, 1, &base);
        const cv::Point at(static_cast<int>(c.x) - ts.width / 2, static_cast<int>(c.y) + ts.height / 2);
        cv::putText(out, text, at, cv::FONT_HERSHEY_PLAIN, 0.7, cv::Scalar(0, 0, 0), 2, cv::LINE_AA);
        cv::putText(out, text, at, cv::FONT_HERSHEY_PLAIN, 0.7, cv::Scalar(255, 255, 255), 1, cv::LINE_AA);
    }
    return out;
}

} // namespace capwatch::pipeline
