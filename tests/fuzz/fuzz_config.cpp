// The config YAML: any bytes either parse into a Config or throw the
// project's FormatError naming the key (anything else escaping is a bug).
#include "capwatch/daemon/common/config.h"
#include "capwatch/storage/errors.h"

#include <cstdint>
#include <string>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    try {
        (void)capwatch::app::parse_config(std::string(reinterpret_cast<const char*>(data), size), "fuzz.yaml");
    } catch (const capwatch::storage::FormatError&) {
    }
    return 0;
}
