#pragma once
// USB discovery: which devices are plugged in, their serial numbers, and
// the /dev nodes their drivers made (ttyACMn / ttyUSBn for the rail's
// controller, videoN for the ZED Mini), read from sysfs so no permission on
// the USB bus is needed. The sysfs and /dev roots are parameters: tests
// build a fake tree. reset_usb_device() uses libusb-1.0 to reset a hung
// camera (the equivalent of unplugging it).

#include <cstdint>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

namespace capwatch::drivers {

inline constexpr uint16_t kStereolabsVendorId = 0x2b03;

struct UsbDeviceInfo {
    std::string sysfs_name;            // "1-2.3": bus 1, port path 2.3
    uint16_t vendor_id = 0, product_id = 0;
    std::string serial, manufacturer, product;
    int busnum = 0, devnum = 0;
    std::vector<std::string> ttys;     // "/dev/ttyACM0", ...
    std::vector<std::string> video;    // "/dev/video0", ... lowest first
    std::string id() const;            // "2b03:f681"
};

struct UsbScan {
    std::vector<UsbDeviceInfo> devices;
    std::string error;                 // why the scan saw nothing, when it could not look
};

struct UsbPaths {
    std::filesystem::path sysfs = "/sys";
    std::filesystem::path dev = "/dev";
};

// Every USB device under <sysfs>/bus/usb/devices. No USB bus (a container,
// CI) is an empty scan with `error` saying so, not an exception.
UsbScan scan_usb(const UsbPaths& paths = {});

struct UsbMatch {
    std::optional<uint16_t> vendor_id, product_id;
    std::string serial;                // empty: any
    bool matches(const UsbDeviceInfo& d) const;
};
// "2341:0043", "2341:0043:SERIAL" or "" (any); throws std::invalid_argument naming the text.
UsbMatch parse_usb_match(const std::string& text);

// The tty of the rail's controller: the first device matching `match`, or
// with no vendor given, the first Arduino or common USB-serial bridge
// (Arduino, CH340, FTDI, CP210x) that has a tty.
std::optional<std::string> find_rail_tty(const UsbScan& scan, const UsbMatch& match = {});
// The ZED camera (Stereolabs vendor id), optionally by serial number.
std::optional<UsbDeviceInfo> find_zed(const UsbScan& scan, const std::string& serial = {});

// Resets the device at bus/devnum through libusb; throws std::runtime_error
// with libusb's reason (no permission, gone, no USB support).
void reset_usb_device(int busnum, int devnum);

} // namespace capwatch::drivers
