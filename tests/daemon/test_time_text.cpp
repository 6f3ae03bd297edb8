#include "capwatch/daemon/common/time_text.h"

#include <catch2/catch.hpp>

using namespace capwatch::app;

TEST_CASE("UTC timestamps round-trip with milliseconds", "[time]") {
    const auto t = parse_utc("2025-03-18T08:00:01.250Z");
    REQUIRE(t);
    CHECK(*t == Approx(1742284801.25));
    CHECK(utc_text(*t) == "2025-03-18T08:00:01.250Z");
    CHECK(utc_text(1742284800.0) == "2025-03-18T08:00:00Z");
    CHECK(utc_text(1742284800.9996) == "2025-03-18T08:00:01Z");
    CHECK_FALSE(parse_utc("2025-03-18 08:00:00"));
    CHECK_FALSE(parse_utc("2025-13-18T08:00:00Z"));
    CHECK_FALSE(parse_utc("2025-03-18T08:00:00+02:00"));
}
