// GRBL 1.1 response lines and status reports, as a board (or line noise on
// the USB serial) may send them.
#include "capwatch/drivers/grbl_protocol.h"

#include <cstdint>
#include <string_view>

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string_view text(reinterpret_cast<const char*>(data), size);
    (void)capwatch::drivers::grbl::parse_line(text);
    (void)capwatch::drivers::grbl::parse_status(text);
    (void)capwatch::drivers::grbl::parse_vec3(text);
    // And as a byte stream, in two pieces split where the input says.
    capwatch::drivers::grbl::LineSplitter lines;
    const size_t cut = size ? data[0] % (size + 1) : 0;
    lines.feed(text.substr(0, cut));
    lines.feed(text.substr(cut));
    while (const auto line = lines.next())
        (void)capwatch::drivers::grbl::parse_line(*line);
    return 0;
}
