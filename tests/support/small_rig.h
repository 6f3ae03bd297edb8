#pragma once
// The small simulated camera the CLI and daemon tests run on
// (small_camera.yaml, shared with the web page's test).

#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>

namespace capwatch::testing {

inline const std::string& small_camera_yaml() {
    static const std::string text = [] {
        const std::string file = std::string(CAPWATCH_SOURCE_DIR) + "/tests/support/small_camera.yaml";
        std::ifstream in(file);
        if (!in)
            throw std::runtime_error(file + ": cannot read");
        std::stringstream s;
        s << in.rdbuf();
        return s.str();
    }();
    return text;
}

} // namespace capwatch::testing
