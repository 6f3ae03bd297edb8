#include "capwatch/drivers/usb.h"

#include <libusb-1.0/libusb.h>

#include <algorithm>
#include <cctype>
#include <cstdlib>
#include <cstdio>
#include <fstream>
#include <memory>
#include <stdexcept>
#include <system_error>

namespace capwatch::drivers {
namespace fs = std::filesystem;

namespace {

std::string read_attr(const fs::path& dir, const char* name) {
    std::ifstream in(dir / name);
    std::string v;
    std::getline(in, v);
    while (!v.empty() && (v.back() == '\n' || v.back() == '\r' || v.back() == ' '))
        v.pop_back();
    return v;
}

std::optional<uint16_t> hex16(const std::string& s) {
    if (s.empty() || s.size() > 4)
        return std::nullopt;
    size_t used = 0;
    unsigned long v = 0;
    try {
        v = std::stoul(s, &used, 16);
    } catch (const std::exception&) {
        return std::nullopt;
    }
    if (used != s.size())
        return std::nullopt;
    return static_cast<uint16_t>(v);
}

// Device nodes under an interface directory: <if>/tty/ttyACM0 (cdc_acm),
// <if>/ttyUSB0 (usb-serial bridges), <if>/video4linux/video0 (uvcvideo).
void collect_nodes(const fs::path& iface, const fs::path& dev, UsbDeviceInfo& d) {
    std::error_code ec;
    for (const auto& sub : {iface / "tty", iface, iface / "video4linux"}) {
        for (const auto& e : fs::directory_iterator(sub, ec)) {
            const std::string n = e.path().filename().string();
            if (n.rfind("ttyACM", 0) == 0 || n.rfind("ttyUSB", 0) == 0)
                d.ttys.push_back((dev / n).string());
            else if (n.rfind("video", 0) == 0 && n.size() > 5 && sub.filename() == "video4linux")
                d.video.push_back((dev / n).string());
        }
    }
}

bool by_number(const std::string& a, const std::string& b) {
    auto num = [](const std::string& s) {
        size_t i = s.size();
        while (i > 0 && std::isdigit(static_cast<unsigned char>(s[i - 1])))
            --i;
        return std::make_pair(s.substr(0, i), i < s.size() ? std::stoi(s.substr(i)) : -1);
    };
    return num(a) < num(b);
}

// libusb's name of an error, with what to do about the usual one.
std::string usb_error(int rc) {
    std::string s = libusb_error_name(rc);
    if (rc == LIBUSB_ERROR_ACCESS)
        s += " (no permission: the udev rule grants the capwatch group access)";
    return s;
}

} // namespace

std::string UsbDeviceInfo::id() const {
    char buf[16];
    std::snprintf(buf, sizeof buf, "%04x:%04x", vendor_id, product_id);
    return buf;
}

UsbScan scan_usb(const UsbPaths& paths) {
    UsbScan scan;
    const fs::path root = paths.sysfs / "bus" / "usb" / "devices";
    std::error_code ec;
    if (!fs::is_directory(root, ec)) {
        scan.error = "no USB bus (" + root.string() + " does not exist)";
        return scan;
    }
    for (const auto& e : fs::directory_iterator(root, ec)) {
        const std::string name = e.path().filename().string();
        if (name.find(':') != std::string::npos) // an interface, read through its device
            continue;
        const fs::path dir = fs::canonical(e.path(), ec);
        if (ec)
            continue;
        const auto vid = hex16(read_attr(dir, "idVendor"));
        const auto pid = hex16(read_attr(dir, "idProduct"));
        if (!vid || !pid)
            continue;
        UsbDeviceInfo d;
        d.sysfs_name = name;
        d.vendor_id = *vid;
        d.product_id = *pid;
        d.serial = read_attr(dir, "serial");
        d.manufacturer = read_attr(dir, "manufacturer");
        d.product = read_attr(dir, "product");
        d.busnum = std::atoi(read_attr(dir, "busnum").c_str());
        d.devnum = std::atoi(read_attr(dir, "devnum").c_str());
        for (const auto& sub : fs::directory_iterator(dir, ec))
            if (sub.path().filename().string().rfind(name + ":", 0) == 0)
                collect_nodes(sub.path(), paths.dev, d);
        std::sort(d.ttys.begin(), d.ttys.end(), by_number);
        std::sort(d.video.begin(), d.video.end(), by_number);
        scan.devices.push_back(std::move(d));
    }
    std::sort(scan.devices.begin(), scan.devices.end(),
              [](const UsbDeviceInfo& a, const UsbDeviceInfo& b) { return a.sysfs_name < b.sysfs_name; });
    if (ec && scan.devices.empty())
        scan.error = root.string() + ": " + ec.message();
    return scan;
}

bool UsbMatch::matches(const UsbDeviceInfo& d) const {
    return (!vendor_id || *vendor_id == d.vendor_id) && (!product_id || *product_id == d.product_id) &&
           (serial.empty() || serial == d.serial);
}

UsbMatch parse_usb_match(const std::string& text) {
    UsbMatch m;
    if (text.empty())
        return m;
    const size_t c1 = text.find(':');
    const size_t c2 = c1 == std::string::npos ? std::string::npos : text.find(':', c1 + 1);
    m.vendor_id = hex16(text.substr(0, c1));
    if (c1 != std::string::npos)
        m.product_id = hex16(text.substr(c1 + 1, c2 == std::string::npos ? std::string::npos : c2 - c1 - 1));
    if (c2 != std::string::npos)
        m.serial = text.substr(c2 + 1);
    if (!m.vendor_id || (c1 != std::string::npos && !m.product_id))
        throw std::invalid_argument("usb id '" + text + "': expected VID:PID[:SERIAL] in hex, e.g. 2341:0043");
    return m;
}

std::optional<std::string> find_rail_tty(const UsbScan& scan, const UsbMatch& match) {
    // Arduino (two vendor ids), WCH CH340, FTDI, Silicon Labs CP210x.
    static constexpr uint16_t kSerialVendors[] = {0x2341, 0x2a03, 0x1a86, 0x0403, 0x10c4};
    for (const UsbDeviceInfo& d : scan.devices) {
        if (d.ttys.empty())
            continue;
        const bool known = std::find(std::begin(kSerialVendors), std::end(kSerialVendors), d.vendor_id) !=
                           std::end(kSerialVendors);
        if (match.vendor_id ? match.matches(d) : (known && match.matches(d)))
            return d.ttys.front();
    }
    return std::nullopt;
}

std::optional<UsbDeviceInfo> find_zed(const UsbScan& scan, const std::string& serial) {
    for (const UsbDeviceInfo& d : scan.devices)
        if (d.vendor_id == kStereolabsVendorId && !d.video.empty() && (serial.empty() || d.serial == serial))
            return d;
    return std::nullopt;
}

void reset_usb_device(int busnum, int devnum) {
    libusb_context* raw = nullptr;
    if (const int rc = libusb_init(&raw); rc != 0)
        throw std::runtime_error(std::string("libusb: cannot initialise: ") + usb_error(rc));
    const std::unique_ptr<libusb_context, void (*)(libusb_context*)> ctx(raw, libusb_exit);
    libusb_device** list = nullptr;
    const ssize_t n = libusb_get_device_list(ctx.get(), &list);
    if (n < 0)
        throw std::runtime_error(std::string("libusb: cannot list devices: ") +
                                 usb_error(static_cast<int>(n)));
    const std::unique_ptr<libusb_device*, void (*)(libusb_device**)> devices(
        list, [](libusb_device** l) { libusb_free_device_list(l, 1); });
    for (ssize_t i = 0; i < n; ++i) {
        libusb_device* dev = list[i];
        if (libusb_get_bus_number(dev) != busnum || libusb_get_device_address(dev) != devnum)
            continue;
        libusb_device_handle* h = nullptr;
        if (const int rc = libusb_open(dev, &h); rc != 0)
            throw std::runtime_error("libusb: cannot open USB device " + std::to_string(busnum) + "/" +
                                     std::to_string(devnum) + ": " + usb_error(rc));
        const std::unique_ptr<libusb_device_handle, void (*)(libusb_device_handle*)> handle(h, libusb_close);
        const int rc = libusb_reset_device(handle.get());
        // NOT_FOUND after a reset means it re-enumerated: that is success.
        if (rc != 0 && rc != LIBUSB_ERROR_NOT_FOUND)
            throw std::runtime_error("libusb: reset of USB device " + std::to_string(busnum) + "/" +
                                     std::to_string(devnum) + " failed: " + usb_error(rc));
        return;
    }
    throw std::runtime_error("libusb: no USB device at bus " + std::to_string(busnum) + " address " +
                             std::to_string(devnum));
}

} // namespace capwatch::drivers
