// USB discovery on a fake sysfs tree shaped as Linux lays it out, and on
// this machine's own (CI has no USB bus: a clear empty result).
#include "capwatch/drivers/usb.h"

#include "temp_dir.h"

#include <catch2/catch.hpp>

#include <fstream>

using namespace capwatch::drivers;
using capwatch::testing::TempDir;
namespace fs = std::filesystem;

namespace {

void attr(const fs::path& dir, const char* name, const std::string& value) {
    fs::create_directories(dir);
    std::ofstream(dir / name) << value << "\n";
}

// /sys/devices/.../<name> holds the attributes and the interfaces;
// /sys/bus/usb/devices/<name> links to it, as the kernel does.
fs::path add_device(const fs::path& sys, const std::string& name, const std::string& vid, const std::string& pid,
                    const std::string& serial, int bus, int dev) {
    const fs::path real = sys / "devices" / "pci0000:00" / ("usb" + std::to_string(bus)) / name;
    attr(real, "idVendor", vid);
    attr(real, "idProduct", pid);
    if (!serial.empty())
        attr(real, "serial", serial);
    attr(real, "busnum", std::to_string(bus));
    attr(real, "devnum", std::to_string(dev));
    fs::create_directories(sys / "bus" / "usb" / "devices");
    fs::create_directory_symlink(real, sys / "bus" / "usb" / "devices" / name);
    return real;
}

} // namespace

TEST_CASE("usb: the rail's tty and the ZED's video node are found by id and serial in sysfs", "[usb]") {
    TempDir dir("usb");
    const fs::path sys = dir / "sys";
    // An Arduino Uno on cdc_acm, a CH340 clone on ch341, a ZED Mini with two video nodes, a hub.
    const fs::path uno = add_device(sys, "1-2", "2341", "0043", "85736323838351F0E1A1", 1, 5);
    fs::create_directories(uno / "1-2:1.0" / "tty" / "ttyACM1");
    const fs::path ch340 = add_device(sys, "1-3", "1a86", "7523", "", 1, 6);
    fs::create_directories(ch340 / "1-3:1.0" / "ttyUSB0");
    const fs::path zed = add_device(sys, "2-1", "2b03", "f681", "OV0001", 2, 3);
    fs::create_directories(zed / "2-1:1.0" / "video4linux" / "video10");
    fs::create_directories(zed / "2-1:1.0" / "video4linux" / "video2");
    add_device(sys, "usb1", "1d6b", "0002", "0000:00:14.0", 1, 1);
    // Interfaces are listed in bus/usb/devices too; they are not devices.
    fs::create_directory_symlink(uno / "1-2:1.0", sys / "bus" / "usb" / "devices" / "1-2:1.0");

    const UsbScan scan = scan_usb({sys, "/dev"});
    CHECK(scan.error.empty());
    REQUIRE(scan.devices.size() == 4);
    CHECK(scan.devices[0].sysfs_name == "1-2");
    CHECK(scan.devices[0].id() == "2341:0043");
    CHECK(scan.devices[0].serial == "85736323838351F0E1A1");
    CHECK(scan.devices[0].ttys == std::vector<std::string>{"/dev/ttyACM1"});
    CHECK(scan.devices[0].busnum == 1);
    CHECK(scan.devices[0].devnum == 5);

    CHECK(find_rail_tty(scan) == std::string("/dev/ttyACM1")); // the first known USB-serial vendor
    CHECK(find_rail_tty(scan, parse_usb_match("1a86:7523")) == std::string("/dev/ttyUSB0"));
    CHECK_FALSE(find_rail_tty(scan, parse_usb_match("2341:0043:OTHER")));
    const auto z = find_zed(scan);
    REQUIRE(z);
    CHECK(z->serial == "OV0001");
    CHECK(z->video.front() == "/dev/video2"); // by number, not by text
    CHECK_FALSE(find_zed(scan, "OV9999"));
}

TEST_CASE("usb: no USB bus, and bad ids, are clear results", "[usb][bad-input]") {
    TempDir dir("usb");
    const UsbScan none = scan_usb({dir / "empty-sys", "/dev"});
    CHECK(none.devices.empty());
    CHECK_THAT(none.error, Catch::Contains("no USB bus"));
    CHECK_FALSE(find_rail_tty(none));
    CHECK_FALSE(find_zed(none));
    CHECK_THROWS_WITH(parse_usb_match("arduino"), Catch::Contains("'arduino'") && Catch::Contains("VID:PID"));
    CHECK_THROWS_WITH(parse_usb_match("2341:zz"), Catch::Contains("2341:zz"));
    // This machine's own bus: whatever is there, scanning never throws.
    CHECK_NOTHROW(scan_usb());
    // Resetting a device that is not there says so.
    CHECK_THROWS_WITH(reset_usb_device(250, 250), Catch::Contains("libusb"));
}
