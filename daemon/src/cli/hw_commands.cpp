// Bring-up commands: drive one device from the command line, with the
// config the daemon will use, and say plainly what it did.
#include "capwatch/daemon/cli/commands.h"
#include "capwatch/daemon/common/convert.h"
#include "capwatch/daemon/common/hardware.h"
#include "capwatch/storage/errors.h"

#include <opencv2/imgcodecs.hpp>

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <vector>
#include <cstdio>
#include <thread>

namespace capwatch::app {

namespace {

void print_status(drivers::Rail& rail) {
    const drivers::RailStatus s = rail.status();
    std::printf("rail: %s at %.3f mm%s%s\n", s.state.c_str(), s.position_mm, s.homed ? ", homed" : "",
                s.state == "Alarm" ? " (locked: `capwatch rail home` homes and unlocks it)" : "");
}

} // namespace

int run_rail(const Config& config, const RailCommand& command) {
    const auto rail = drivers::make_rail(config.rail.backend, to_drivers(config.rail),
                                         [](const std::string& line) { spdlog::info("{}", line); });
    // `status` only looks: no homing, no unlocking.
    rail->init(command.action != "status");
    std::printf("rail: %s\n", rail->describe().c_str());
    for (const std::string& w : rail->warnings())
        std::printf("rail: warning: %s\n", w.c_str());
    if (command.action == "home") {
        rail->home();
    } else if (command.action == "move") {
        rail->move_to(command.mm);
    } else if (command.action == "scan") {
        const auto t0 = std::chrono::steady_clock::now();
        for (int i = 0; i < config.rail.stops; ++i) {
            rail->move_to(config.rail.stop_mm(i));
            std::this_thread::sleep_for(std::chrono::duration<double>(config.rail.settle_s));
            std::printf("rail: stop %2d at %.1f mm\n", i, config.rail.stop_mm(i));
        }
        rail->move_to(config.rail.park_mm);
        std::printf("rail: %d stops and park in %.1f s\n", config.rail.stops,
                    std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    print_status(*rail);
    return 0;
}

int run_camera(const Config& config, const CameraCommand& command) {
    Hardware hw(config);
    drivers::Camera& camera = hw.camera();
    camera.open();
    const double rail_mm = command.rail_mm.value_or(config.rail.stop_mm(0));
    drivers::FramePtr frame;
    {
        drivers::LightsOn lights(hw.light(), config.light.warmup_s);
        frame = camera.grab(rail_mm, std::chrono::milliseconds(static_cast<long>(config.camera.grab_timeout_s * 1000)));
    }
    drivers::check_frame(*frame, config.camera.width, config.camera.height, camera.describe());
    std::filesystem::create_directories(command.out);
    const auto rgb = command.out / "rgb.png", depth = command.out / "depth.png";
    if (!cv::imwrite(rgb.string(), frame->bgr) || !cv::imwrite(depth.string(), frame->depth))
        throw storage::IoError(command.out.string() + ": cannot write the frame's images");
    const double covered =
        static_cast<double>(cv::countNonZero(frame->depth)) / static_cast<double>(frame->depth.total());
    // The depth under the lens: what a tape measure from the camera reads.
    const cv::Rect centre(frame->depth.cols / 2 - 40, frame->depth.rows / 2 - 40, 80, 80);
    const cv::Mat_<uint16_t> under_lens = frame->depth(centre);
    std::vector<uint16_t> values;
    for (const uint16_t v : under_lens)
        if (v != 0)
            values.push_back(v);
    double median_mm = 0;
    if (!values.empty()) {
        std::nth_element(values.begin(), values.begin() + static_cast<long>(values.size() / 2), values.end());
        median_mm = values[values.size() / 2] * frame->depth_unit_mm;
    }
    std::ofstream(command.out / "frame.yaml") << "camera: \"" << camera.describe() << "\"\nserial: \""
                                              << frame->camera_serial << "\"\nframe_id: " << frame->frame_id
                                              << "\nrail_mm: " << rail_mm << "\ndepth_unit_mm: " << frame->depth_unit_mm
                                              << "\nfx: " << frame->fx << "\nfy: " << frame->fy << "\ncx: " << frame->cx
                                              << "\ncy: " << frame->cy << "\n";
    std::printf("camera: %s\n", camera.describe().c_str());
    std::printf("camera: frame %llu, %dx%d, depth on %.1f %% of pixels, %.1f mm under the lens (the casing: %.1f mm)\n",
                static_cast<unsigned long long>(frame->frame_id), frame->bgr.cols, frame->bgr.rows, 100.0 * covered,
                median_mm, config.camera.height_mm);
    std::printf("camera: wrote %s, %s and frame.yaml\n", rgb.string().c_str(), depth.string().c_str());
    return 0;
}

} // namespace capwatch::app
