#include "capwatch/storage/yaml_fields.h"

#include <catch2/catch.hpp>

using capwatch::storage::FormatError;
using capwatch::storage::YamlMap;
using Catch::Matchers::Contains;

TEST_CASE("YAML fields read with their types and defaults", "[storage][yaml]") {
    const YamlMap y = YamlMap::parse("a: 1.5\nb: 7\nc: text\nd: true\ne: {f: 2}\n", "x.yaml");
    CHECK(y.number("a", 0, 10) == Approx(1.5));
    CHECK(y.integer("b", 0, 10) == 7);
    CHECK(y.string("c") == "text");
    CHECK(y.boolean("d", false));
    CHECK(y.map("e").integer("f", 0, 5) == 2);
    CHECK(y.number("missing", 0, 10, 4.0) == Approx(4.0));
    CHECK_NOTHROW(y.reject_unknown_keys());
}

TEST_CASE("A wrong type names file, line, key path and what was expected", "[storage][yaml]") {
    const YamlMap y = YamlMap::parse("stitch:\n  strip_px: wide\n", "conf.yaml");
    const YamlMap s = y.map("stitch");
    CHECK_THROWS_WITH(s.integer("strip_px", 8, 360),
                      Contains("conf.yaml:2:13") && Contains("stitch.strip_px") && Contains("integer in [8, 360]") &&
                          Contains("'wide'"));
}

TEST_CASE("Out of range, missing and unknown keys are refused", "[storage][yaml]") {
    const YamlMap y = YamlMap::parse("n: 500\nspacing_mm: 60\nspacing_mn: 61\n", "r.yaml");
    CHECK_THROWS_WITH(y.number("n", 0, 100), Contains("r.yaml:1") && Contains("n: expected a number in [0, 100]"));
    CHECK_THROWS_WITH(y.number("absent", 0, 1), Contains("absent: missing (required)"));
    y.number("spacing_mm", 0, 100);
    CHECK_THROWS_WITH(y.reject_unknown_keys(), Contains("r.yaml:3:1") && Contains("spacing_mn: unknown key") &&
                                                   Contains("spacing_mm"));
}

TEST_CASE("Broken YAML and a non-mapping top level are refused", "[storage][yaml]") {
    CHECK_THROWS_AS(YamlMap::parse("a: [1, 2\n", "bad.yaml"), FormatError);
    CHECK_THROWS_WITH(YamlMap::parse("a: [1, 2\n", "bad.yaml"), Contains("bad.yaml:") && Contains("not valid YAML"));
    CHECK_THROWS_WITH(YamlMap::parse("- 1\n- 2\n", "list.yaml"), Contains("top level must be a mapping"));
    CHECK_THROWS_WITH(YamlMap::load_file("/nonexistent/capwatch.yaml"), Contains("/nonexistent/capwatch.yaml"));
}

TEST_CASE("Lists of mappings name the item that is wrong", "[storage][yaml]") {
    const YamlMap y = YamlMap::parse("frames:\n  - index: 0\n  - index: x\n", "scan.yaml");
    const auto items = y.list_of_maps("frames");
    REQUIRE(items.size() == 2);
    CHECK(items[0].integer("index", 0, 9) == 0);
    CHECK_THROWS_WITH(items[1].integer("index", 0, 9), Contains("scan.yaml:3") && Contains("frames[1].index"));
    CHECK_THROWS_WITH(y.choice("frames", {"a", "b"}), Contains("expected one of a, b"));
}
