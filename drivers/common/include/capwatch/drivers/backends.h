#pragma once
// The name -> factory tables of the device kinds (rail, camera, light)
// share how an unknown name fails: at start-up, listing the known ones.

#include <stdexcept>
#include <string>
#include <vector>

namespace capwatch::drivers {

[[noreturn]] inline void unknown_backend(const std::string& kind, const std::string& name,
                                         const std::vector<std::string>& known) {
    std::string list;
    for (const std::string& n : known) {
        if (!list.empty())
            list += ", ";
        list += n;
    }
    throw std::invalid_argument("unknown " + kind + " backend '" + name + "' (known: " + list + ")");
}

} // namespace capwatch::drivers
